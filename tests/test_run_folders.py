"""Run folders are safe to hand around and to share: no file is unpickled, checkpoints round-trip
the whole training state, a folder has one writer at a time, finished work is kept."""

import fcntl
import json
import os
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from latent_envs._io import LOCK_NAME, atomic_write, run_lock
from latent_envs.cli import main
from latent_envs.latent.decoder import CARD, Decoder
from latent_envs.pretraining.autoencoder import (
    TrainConfig,
    _restore,
    load_checkpoint,
    save_checkpoint,
    train_autoencoder,
)
from latent_envs.pretraining.dataset import generate_dataset
from latent_envs.pretraining.latent_space import dataset_returns
from latent_envs.pretraining.pretrain import CHECKPOINT, pretrain

RECIPE = {"family": "mountaincar", "size": "small", "n": 60, "latent_dim": 1, "seed": 0}


class Payload:
    """Unpickling it writes the file ``target``."""

    def __init__(self, target: Path):
        self.target = target

    def __reduce__(self):
        return (Path.write_text, (self.target, "pwned"))


@pytest.fixture(scope="module")
def tiny_dataset():
    return generate_dataset("mountaincar", "small", n=60, seed=0, progress=False)


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A finished 2-epoch run folder."""
    out = tmp_path_factory.mktemp("finished")
    pretrain(**RECIPE, out=out, config=TrainConfig(epochs=2), progress=False)
    return out


def run_copy(finished, tmp_path):
    folder = tmp_path / "run"
    shutil.copytree(finished, folder)
    return folder


# -- no pickle ------------------------------------------------------------------------------------
def test_a_pickle_checkpoint_in_the_run_folder_is_never_loaded(finished, tmp_path, capsys):
    target = tmp_path / "pwned.txt"
    for name in ("checkpoint.pt", CHECKPOINT):  # a pickle beside the checkpoint, and one in its place
        folder = tmp_path / name
        folder.mkdir()
        shutil.copy(finished / "dataset.npz", folder)
        torch.save({"config": Payload(target)}, folder / name)
        code = main(["pretrain", "--family", "mountaincar", "--size", "small", "--n", "60", "--latent-dim", "1",
                     "--epochs", "2", "--out", str(folder), "--quiet"])
        err = capsys.readouterr().err
        assert (code, str(folder / name) in err) == ((0, False) if name == "checkpoint.pt" else (2, True)), err
        assert not target.exists()


@pytest.mark.parametrize("damage", ["truncate", "garbage", "empty"])
def test_a_damaged_checkpoint_is_a_clear_error_naming_it(finished, tmp_path, capsys, damage):
    folder = run_copy(finished, tmp_path)
    path = folder / CHECKPOINT
    data = path.read_bytes()
    path.write_bytes({"truncate": data[: len(data) // 2], "garbage": os.urandom(4096), "empty": b""}[damage])
    assert main(["pretrain", "--family", "mountaincar", "--size", "small", "--n", "60", "--latent-dim", "1",
                 "--epochs", "3", "--out", str(folder), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("latent-envs: error:") and str(path) in err and "Traceback" not in err


def test_a_pickled_returns_cache_is_not_unpickled(tiny_dataset, tmp_path):
    target, cache = tmp_path / "pwned.txt", tmp_path / "returns.npz"
    np.savez(cache, **{"MountainCarStandard-v0": np.array([Payload(target)], dtype=object)})
    with pytest.raises(ValueError, match=str(cache)):
        dataset_returns(tiny_dataset, cache=cache)
    assert not target.exists()


def test_no_module_of_the_package_unpickles():
    root = Path(__file__).resolve().parents[1] / "latent_envs"
    for path in root.rglob("*.py"):
        text = path.read_text()
        for unsafe in ("torch.load(", "import pickle", "pickle.load", "weights_only=False", "allow_pickle=True"):
            assert unsafe not in text, (path, unsafe)
        assert text.count("np.load(") == text.count("allow_pickle=False"), path


# -- checkpoints round-trip the training state ------------------------------------------------------
def test_the_checkpoint_round_trips_adam_and_the_plateau_schedule_exactly(tmp_path):
    torch.manual_seed(0)
    model = torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.ELU(), torch.nn.Linear(4, 2))
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-2, fused=True)
    scheduler = torch.optim.lr_scheduler.ReduceLROnPlateau(optimizer, factor=0.5, patience=0)
    for loss in (3.0, 4.0, 5.0):  # two bad epochs: the rate is halved twice
        model(torch.randn(5, 3)).square().sum().backward()
        optimizer.step()
        scheduler.step(loss)
    gen = torch.Generator().manual_seed(3)
    torch.randperm(10, generator=gen)
    best = {k: v + 1 for k, v in model.state_dict().items()}
    record = {"epoch": 1, "train": 0.2, "holdout": 0.1, "lr": 5e-3}
    save_checkpoint(tmp_path / "c.st", model, optimizer, scheduler, gen, [record], best, {"config": {}, "dataset": []})
    tensors, meta = load_checkpoint(tmp_path / "c.st")
    assert meta["scheduler"] == scheduler.state_dict() and optimizer.param_groups[0]["lr"] == 2.5e-3
    twin = torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.ELU(), torch.nn.Linear(4, 2))
    opt2 = torch.optim.Adam(twin.parameters(), lr=1.0, fused=True)
    sched2 = torch.optim.lr_scheduler.ReduceLROnPlateau(opt2, factor=0.5, patience=0)
    gen2 = torch.Generator()
    history, best2 = _restore(tmp_path / "c.st", tensors, meta, twin, opt2, sched2, gen2)
    assert history == [record] and sched2.state_dict() == scheduler.state_dict()
    assert all(torch.equal(best2[k], best[k]) for k in best)
    want, got = optimizer.state_dict(), opt2.state_dict()
    assert [dict(g, betas=list(g["betas"])) for g in want["param_groups"]] == [
        dict(g, betas=list(g["betas"])) for g in got["param_groups"]]
    for i, state in want["state"].items():
        assert all(torch.equal(got["state"][i][k], v) for k, v in state.items())
    assert torch.equal(gen2.get_state(), gen.get_state())


def test_training_resumed_to_more_epochs_equals_an_uninterrupted_run(tiny_dataset, tmp_path):
    config = TrainConfig(epochs=4, lr=3e-3, plateau_patience=0)  # the schedule halves the rate too
    full = train_autoencoder(tiny_dataset, config, progress=False)
    train_autoencoder(tiny_dataset, replace(config, epochs=2), checkpoint=tmp_path / "c.st", progress=False)
    extended = train_autoencoder(tiny_dataset, config, checkpoint=tmp_path / "c.st", progress=False)
    assert extended.history == full.history and len({h["lr"] for h in full.history}) > 1
    for name, tensor in full.model.state_dict().items():
        assert torch.equal(extended.model.state_dict()[name], tensor), name
    for name, tensor in full.best_state.items():
        assert torch.equal(extended.best_state[name], tensor), name


# -- one writer per folder ----------------------------------------------------------------------------
def test_a_second_writer_of_a_run_folder_is_refused(finished, tmp_path, capsys):
    folder = run_copy(finished, tmp_path)
    card = (folder / CARD).read_bytes()
    with run_lock(folder):
        assert main(["pretrain", "--family", "mountaincar", "--size", "small", "--n", "60", "--latent-dim", "2",
                     "--epochs", "2", "--out", str(folder), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert str(folder) in err and f"pid {os.getpid()}" in err
    assert (folder / CARD).read_bytes() == card
    with run_lock(folder):  # released: the lock can be taken again
        pass


def test_the_refusal_names_the_other_process(finished, tmp_path, capsys):
    folder = run_copy(finished, tmp_path)
    holder = subprocess.Popen(  # another process that holds the folder's lock as run_lock does
        [sys.executable, "-c", "import fcntl, os, sys, time; fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT); "
         "fcntl.flock(fd, fcntl.LOCK_EX); os.write(fd, f'{os.getpid()}\\n'.encode()); print('locked', flush=True); "
         "time.sleep(60)", str(folder / LOCK_NAME)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline() == "locked\n"
        with pytest.raises(ValueError) as refused:
            pretrain(**RECIPE, out=folder, config=TrainConfig(epochs=3), progress=False)
        assert f"{folder} is in use by another latent-envs process (pid {holder.pid})" in str(refused.value)
    finally:
        holder.kill()
        holder.wait()
    assert pretrain(**RECIPE, out=folder, config=TrainConfig(epochs=3), progress=False).card["epoch"] == 3


def test_an_unwritable_output_folder_is_a_clear_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(ValueError, match=str(blocker)):
        pretrain(**RECIPE, out=blocker / "run", progress=False)


# -- finished work is kept --------------------------------------------------------------------------
def test_the_best_decoder_of_a_run_evaluates_on_its_runs_dataset(finished, tmp_path, capsys):
    folder = run_copy(finished, tmp_path)
    assert main(["evaluate", str(folder / "best"), "--quiet"]) == 0
    assert Decoder.load(folder / "best").card["recovery"]["codes"] > 0
    assert not (folder / "best" / "dataset.npz").exists()  # the run's own recipe, not a regenerated copy


def test_rerunning_a_finished_pretrain_leaves_it_untouched(finished, tmp_path, capsys):
    folder = run_copy(finished, tmp_path)
    decoder = Decoder.load(folder)
    decoder.card["recovery"] = {"box": "minmax", "tasks": {"MountainCarStandard-v0": 0.5}}
    decoder.save_card(folder)
    files = {p: p.read_bytes() for p in folder.rglob("*") if p.is_file() and p.name != LOCK_NAME}
    assert main(["pretrain", "--family", "mountaincar", "--size", "small", "--n", "60", "--latent-dim", "1",
                 "--epochs", "2", "--out", str(folder), "--quiet"]) == 0
    assert "finished" in capsys.readouterr().out
    assert {p: p.read_bytes() for p in files} == files
    assert json.loads((folder / CARD).read_text())["recovery"]["tasks"] == {"MountainCarStandard-v0": 0.5}


def test_a_finished_pretrain_extends_to_more_epochs(finished, tmp_path):
    folder = run_copy(finished, tmp_path)
    extended = pretrain(**RECIPE, out=folder, config=TrainConfig(epochs=3), progress=False)
    fresh = pretrain(**RECIPE, out=tmp_path / "fresh", config=TrainConfig(epochs=3), progress=False)
    assert extended.card["epoch"] == 3 and extended.card["history"] == fresh.card["history"]
    z = np.linspace(-2, 2, 9)[:, None]
    np.testing.assert_array_equal(Decoder.load(folder).decode(z), fresh.decode(z))
    best = Decoder.load(tmp_path / "fresh" / "best").decode(z)
    np.testing.assert_array_equal(Decoder.load(folder / "best").decode(z), best)


@pytest.mark.parametrize("bad", [{"keep": 1.5}, {"size": "huge"}, {"n": 10}, {"latent_dim": 0}, {"family": "pong"},
                                 {"config": TrainConfig(epochs=0)}])
def test_pretrain_with_invalid_arguments_creates_no_folder(tmp_path, bad):
    with pytest.raises(ValueError):
        pretrain(**{**RECIPE, **bad}, out=tmp_path / "run", progress=False)
    assert not (tmp_path / "run").exists()


# -- temporary files --------------------------------------------------------------------------------
def test_atomic_write_removes_the_stale_temporary_files_of_its_target(tmp_path):
    stale = [tmp_path / ".card.json.abc123.tmp", tmp_path / ".card.json.zz.tmp"]
    for path in stale:
        path.write_bytes(b"")
    other = tmp_path / ".other.json.abc.tmp"
    other.write_bytes(b"")
    in_progress = tmp_path / ".card.json.busy.tmp"
    in_progress.write_bytes(b"")
    fd = os.open(in_progress, os.O_RDONLY)
    fcntl.flock(fd, fcntl.LOCK_EX)  # a write of another process under way
    try:
        atomic_write(tmp_path / "card.json", lambda tmp: Path(tmp).write_text("{}"))
    finally:
        os.close(fd)
    assert (tmp_path / "card.json").read_text() == "{}"
    assert not any(p.exists() for p in stale) and other.exists() and in_progress.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["card.json", other.name, in_progress.name])


def test_a_failed_atomic_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "x.json"
    path.write_text("old")

    def fail(tmp):
        Path(tmp).write_text("half")
        raise RuntimeError("killed")

    with pytest.raises(RuntimeError):
        atomic_write(path, fail)
    assert path.read_text() == "old" and sorted(tmp_path.iterdir()) == [path]



def test_an_atomic_write_into_a_folder_that_cannot_be_made_names_the_file(tmp_path):
    (tmp_path / "f").write_text("")  # a file where the folder would be
    with pytest.raises(ValueError, match=r"cannot write .*/f/sub/x\.json"):
        atomic_write(tmp_path / "f" / "sub" / "x.json", lambda tmp: Path(tmp).write_text("{}"))


def test_an_atomic_write_gives_the_file_the_umasks_permissions_without_changing_it(tmp_path, monkeypatch):
    mask = os.umask(0o027)
    try:
        with monkeypatch.context() as patch:  # another thread would create its files under a changed umask
            patch.setattr(os, "umask", lambda *_: pytest.fail("the umask was changed"))
            atomic_write(tmp_path / "x.json", lambda tmp: Path(tmp).write_text("{}"))
    finally:
        os.umask(mask)
    assert (tmp_path / "x.json").stat().st_mode & 0o777 == 0o640
