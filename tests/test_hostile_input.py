"""Hostile files and bad input: a run folder never chooses what is imported, nothing is written
through a link it holds, training never ends in a silent NaN, nothing hangs, and every bad value
is a one-line error at the command line (exit 2), never a traceback."""

import json
import os
import resource
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from safetensors import safe_open
from safetensors.torch import load_file, save_file

import latent_envs
from latent_envs._io import LOCK_NAME, atomic_write, run_lock
from latent_envs.cli import main
from latent_envs.envs.gym_family import GymFamily
from latent_envs.latent.decoder import CARD, Decoder, decoder_network
from latent_envs.pretraining.autoencoder import TrainConfig, train_autoencoder
from latent_envs.pretraining.dataset import PolicyDataset, generate_dataset
from latent_envs.pretraining.pretrain import CHECKPOINT, pretrain

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A finished 1-epoch run folder of Mountain Car Small policies."""
    out = tmp_path_factory.mktemp("finished")
    pretrain("mountaincar", "small", n=40, latent_dim=2, seed=0, out=out, config=TrainConfig(epochs=1),
             progress=False)
    return out


def copy_of(folder: Path, tmp_path: Path, name: str = "run") -> Path:
    target = tmp_path / name
    shutil.copytree(folder, target)
    return target


def edit_card(folder: Path, edit) -> None:
    card = json.loads((folder / CARD).read_text())
    edit(card)
    (folder / CARD).write_text(json.dumps(card))


def pendulum_decoder(folder: Path, env_id: str = "Pendulum-v1", **family) -> Path:
    """A (random) decoder of a Pendulum-v1 family saved in ``folder``, its card's env entry
    naming ``env_id`` and the ``family`` fields given."""
    fam = GymFamily("Pendulum-v1", [-1.0, -1.0, -8.0], [1.0, 1.0, 8.0], [-2.0], [2.0], 200)
    policies = latent_envs.policy_family(fam, "small")
    quantiles = torch.tensor([-2.0, -1.0, 0.0, 1.0, 2.0], dtype=torch.float64)[:, None].repeat(1, 2)
    p = policies.num_params
    Decoder(decoder_network(2, p), torch.zeros(p), torch.ones(p), quantiles,
            {"family": "Pendulum-v1", "size": "small", "env": fam.to_json()}).save(folder)
    edit_card(folder, lambda card: card["env"].update(env_id=env_id, **family))
    return folder


def one_line_error(capsys, argv: list[str]) -> str:
    """Run the CLI on ``argv``; assert it exits 2 with a one-line message; return it."""
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("latent-envs: error: "), err
    return err


# -- 1. a file never chooses what is imported -------------------------------------------------------
def test_a_card_naming_a_module_imports_nothing(tmp_path):
    marker = tmp_path / "imported.txt"
    (tmp_path / "evilrun").mkdir()
    (tmp_path / "evilrun" / "__init__.py").write_text(f"open({str(marker)!r}, 'w').write('pwned')\n")
    run = pendulum_decoder(tmp_path / "evilrun_run", env_id="evilrun:Pendulum-v1")
    proc = subprocess.run([sys.executable, "-m", "latent_envs.cli", "evaluate", run.name], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120)
    assert not marker.exists()
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "names a module to import ('evilrun')" in proc.stderr and "--gym-packages evilrun" in proc.stderr


def test_family_json_from_a_dataset_or_profile_with_a_module_is_refused(tmp_path):
    family = GymFamily("Pendulum-v1", [-1.0] * 3, [1.0] * 3, [-2.0], [2.0], 200).to_json()
    with pytest.raises(ValueError, match="names a module to import"):
        GymFamily.from_json({**family, "env_id": "this:Pendulum-v1"})
    data = generate_dataset("mountaincar", "small", n=20, k=3, progress=False)
    meta = {"format": "latent-envs-dataset/1", "family": {**family, "env_id": "os:Pendulum-v1"}, "size": "small",
            "seed": 0, "n": 20, "keep": 0.9, "k": 3, "timings": {}}
    with open(tmp_path / "d.npz", "wb") as f:
        np.savez(f, meta=np.array(json.dumps(meta)), indices=data.indices, novelty=data.novelty)
    with pytest.raises(ValueError, match="malformed dataset recipe.*names a module"):
        PolicyDataset.load(tmp_path / "d.npz")


def test_an_unregistered_env_of_a_card_names_the_module_to_pass(tmp_path, capsys):
    run = pendulum_decoder(tmp_path / "run", env_id="mine/Pendulum-v1", module="mypackage.envs")
    err = one_line_error(capsys, ["optimize", "mine/Pendulum-v1", "--decoder", str(run), "--out", str(tmp_path / "o")])
    assert "mine/Pendulum-v1 is not a registered Gymnasium env" in err and "--gym-packages mypackage.envs" in err


# -- 2. no write through a link ----------------------------------------------------------------------
@pytest.mark.parametrize("link", ["symbolic", "hard"])
def test_the_run_lock_never_writes_through_a_link(tmp_path, capsys, link):
    victim = tmp_path / "victim.txt"
    victim.write_text("precious\n")
    out = tmp_path / "out"
    out.mkdir()
    (os.symlink if link == "symbolic" else os.link)(victim, out / LOCK_NAME)
    with pytest.raises(ValueError, match="symbolic link" if link == "symbolic" else "hard link"), run_lock(out):
        pass
    err = one_line_error(capsys, ["optimize", "--generations", "1", "--warm-start", "0", "--out", str(out)])
    assert LOCK_NAME in err
    assert victim.read_text() == "precious\n"


def test_an_output_file_that_is_a_link_is_replaced_not_written_through(tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("precious\n")
    (tmp_path / "out").mkdir()
    os.symlink(victim, tmp_path / "out" / "summary.json")
    atomic_write(tmp_path / "out" / "summary.json", lambda tmp: Path(tmp).write_text("{}"))
    assert victim.read_text() == "precious\n" and not (tmp_path / "out" / "summary.json").is_symlink()


# -- 3. no silent NaN ----------------------------------------------------------------------------------
@pytest.mark.parametrize("lr", ["inf", "nan", "1e6", "0", "-1"])
def test_absurd_learning_rates_are_refused_before_any_work(tmp_path, capsys, lr):
    err = one_line_error(capsys, ["pretrain", "--family", "mountaincar", "--n", "40", "--out", str(tmp_path / "r"),
                                  "--lr", lr, "--quiet"])
    assert "lr must be a finite number > 0 and <= 1" in err and not (tmp_path / "r").exists()


def test_a_diverging_training_stops_and_keeps_the_last_finite_checkpoint(tmp_path, monkeypatch):
    dataset = generate_dataset("mountaincar", "small", n=40, progress=False)
    path = tmp_path / CHECKPOINT
    train_autoencoder(dataset, TrainConfig(epochs=3), checkpoint=path, progress=False, stop_after=1)
    monkeypatch.setattr("latent_envs.pretraining.autoencoder.behaviour_loss_backward", lambda *args: float("nan"))
    with pytest.raises(ValueError, match=f"training diverged at epoch 2 .*{CHECKPOINT} keeps epoch 1"):
        train_autoencoder(dataset, TrainConfig(epochs=3), checkpoint=path, progress=False)
    with safe_open(path, "pt") as f:
        assert len(json.loads(f.metadata()["state"])["history"]) == 1


def damage_checkpoint(folder: Path, edit_meta=None, edit_tensors=None) -> None:
    path = folder / CHECKPOINT
    tensors = load_file(path)
    with safe_open(path, "pt") as f:
        meta = json.loads(f.metadata()["state"])
    if edit_meta:
        edit_meta(meta)
    if edit_tensors:
        edit_tensors(tensors)
    save_file(tensors, path, metadata={"state": json.dumps(meta)})


CHECKPOINT_DAMAGE = {
    "nan weights": (None, lambda t: t["model.encoder.0.weight"].fill_(float("nan"))),
    "inf best": (None, lambda t: t["best.decoder.3.bias"].fill_(float("inf"))),
    "string lr": (lambda m: m["param_groups"][0].update(lr="0.001"), None),
    "huge lr": (lambda m: m["param_groups"][0].update(lr=1e300), None),
    "scheduler": (lambda m: m.update(scheduler=5), None),
    "scheduler field": (lambda m: m["scheduler"].update(num_bad_epochs="many"), None),
    "history": (lambda m: m.update(history=[1, 2]), None),
    "history nan": (lambda m: m["history"][0].update(train=float("nan")), None),
}


@pytest.mark.parametrize("damage", CHECKPOINT_DAMAGE, ids=list(CHECKPOINT_DAMAGE))
def test_a_resumed_checkpoint_with_bad_state_is_refused(finished, tmp_path, capsys, damage):
    run = copy_of(finished, tmp_path)
    edit_meta, edit_tensors = CHECKPOINT_DAMAGE[damage]
    damage_checkpoint(run, edit_meta, edit_tensors)
    err = one_line_error(capsys, ["pretrain", "--family", "mountaincar", "--size", "small", "--n", "40",
                                  "--epochs", "2", "--out", str(run), "--quiet"])
    assert str(run / CHECKPOINT) in err


# -- 4. no hang ------------------------------------------------------------------------------------------
def run_python(code: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO)


def test_a_latent_env_over_an_env_without_time_limit_is_refused_not_hung():
    proc = run_python("""
        import gymnasium as gym, numpy as np, latent_envs
        env = gym.make("latent_envs/MountainCarStandard-v0").unwrapped   # no TimeLimit
        try:
            latent_envs.LatentActionEnv(env, "mountaincar-medium-2d").step(np.zeros(2))
        except ValueError as error:
            print("refused:", error)
    """)
    assert proc.returncode == 0 and "refused:" in proc.stdout and "TimeLimit" in proc.stdout


def test_a_card_asking_for_a_huge_population_is_refused_at_once(tmp_path):
    run = pendulum_decoder(tmp_path / "run", pgpe={"popsize": 10**9, "std_init": 0.3, "center_lr": 0.1,
                                                   "std_lr": 0.1, "center_lr_final": 0.2, "generations": 200})
    proc = subprocess.run([sys.executable, "-m", "latent_envs.cli", "optimize", "Pendulum-v1", "--decoder", str(run),
                           "--settings", "paper", "--out", str(tmp_path / "o")],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "popsize must be an integer from 2 to 10,000" in proc.stderr
    assert not (tmp_path / "o").exists()


# -- 5-7. one line at the command line, exit 2 ---------------------------------------------------------
def nested(folder: Path) -> None:
    (folder / CARD).write_text("[" * 100_000 + "]" * 100_000)


CARD_DAMAGE = {
    "nested 100k levels": nested,
    "latent_dim 1e12": lambda f: edit_card(f, lambda c: c.update(latent_dim=10**12)),
    "latent_dim 1e8": lambda f: edit_card(f, lambda c: c.update(latent_dim=10**8)),
    "storage int8": lambda f: edit_card(f, lambda c: c.update(storage="int8")),
    "num_params string": lambda f: edit_card(f, lambda c: c.update(num_params="17")),
    "not an object": lambda f: (f / CARD).write_text("[1, 2]"),
    "not UTF-8": lambda f: (f / CARD).write_bytes(b"\xff\xfe{"),
    "an integer of 5,000 digits": lambda f: (f / CARD).write_text('{"latent_dim": ' + "9" * 5000 + "}"),
}


@pytest.mark.parametrize("damage", CARD_DAMAGE, ids=list(CARD_DAMAGE))
def test_a_damaged_card_is_one_line(finished, tmp_path, capsys, damage):
    run = copy_of(finished, tmp_path)
    CARD_DAMAGE[damage](run)
    err = one_line_error(capsys, ["evaluate", str(run), "--quiet"])
    assert str(run / CARD) in err


BAD_COMMANDS = {
    "random --n 1e9": (["random", "--n", str(10**9)], "more than this machine's"),
    "random --episodes 1e11": (["random", "--n", "10", "--episodes", str(10**11)], "more than this machine's"),
    "pretrain --latent-dim 1e9": (
        ["pretrain", "--family", "mountaincar", "--latent-dim", str(10**9), "--out", "{tmp}/r"],
        "latent_dim must be an integer from 1 to 1,024"),
    "pretrain --epochs 1e12": (["pretrain", "--family", "mountaincar", "--epochs", str(10**12), "--out", "{tmp}/r"],
                               "epochs must be an integer from 0 to"),
    "pretrain --keep nan": (["pretrain", "--family", "mountaincar", "--keep", "nan", "--out", "{tmp}/r"],
                            "keep must be a finite number"),
    "pretrain --env nomodule:Foo-v0": (["pretrain", "--env", "nomodule:Foo-v0", "--out", "{tmp}/r"],
                                       "cannot import 'nomodule'"),
    "pretrain --out ''": (["pretrain", "--family", "mountaincar", "--out", ""], "out must name the run's folder"),
    "pretrain without a family": (["pretrain", "--out", "{tmp}/r"], "pretrain needs --family"),
    "pretrain --env a latent task": (["pretrain", "--env", "latent_envs/LatentMountainCarStandard-v0", "--out",
                                      "{tmp}/r"], "is a latent-envs task: pretrain its family"),
    "optimize --warm-start 1e11": (["optimize", "--warm-start", str(10**11), "--out", "{tmp}/o"],
                                   "warm_start must be an integer from 0 to 1,000,000"),
    "optimize --generations 1e9": (["optimize", "--generations", str(10**9), "--out", "{tmp}/o"],
                                   "generations must be an integer from 1 to 1,000,000"),
    "optimize --final-episodes 1e15": (["optimize", "--generations", "1", "--final-episodes", str(10**15),
                                        "--out", "{tmp}/o"], "final_episodes must be an integer from 1 to 1,000,000"),
    "--gym-packages nomodule": (["tasks", "--gym-packages", "nomodule_xyz"], "--gym-packages nomodule_xyz: cannot"),
    "grid --seeds 0-1e11": (["grid", "--tasks", "MountainCarStandard-v0", "--seeds", "0-100000000000", "--out",
                             "{tmp}/g"], "a grid takes at most 10,000 seeds"),
    "grid --num-cpus 1e12": (["grid", "--tasks", "MountainCarStandard-v0", "--num-cpus", str(10**12), "--out",
                              "{tmp}/g"], "num_cpus must be an integer from 1 to 4,096"),
    "grid --decoder missing": (["grid", "--tasks", "MountainCarStandard-v0", "--decoder", "{tmp}/none", "--out",
                                "{tmp}/g"], "no decoder at"),
    "random --n 1e30": (["random", "--n", str(10**30)], "--n must be an integer from 1 to 1,000,000,000"),
}


@pytest.mark.parametrize("case", BAD_COMMANDS, ids=list(BAD_COMMANDS))
def test_bad_command_lines_are_one_line_errors(tmp_path, capsys, case):
    argv, message = BAD_COMMANDS[case]
    err = one_line_error(capsys, [a.replace("{tmp}", str(tmp_path)) for a in argv])
    assert message in err


def test_a_full_disk_during_pretrain_is_one_line_naming_the_file(tmp_path):
    # RLIMIT_FSIZE below the checkpoint's size: writes past it fail with EFBIG as on a full disk
    # (Python ignores SIGXFSZ)
    limit = 16 * 1024
    proc = subprocess.run(
        [sys.executable, "-m", "latent_envs.cli", "pretrain", "--family", "mountaincar", "--size", "small", "--n", "40",
         "--epochs", "1", "--out", str(tmp_path / "r"), "--quiet"],
        capture_output=True, text=True, timeout=120,
        preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit)))
    err = proc.stderr.strip()
    assert proc.returncode == 2 and "Traceback" not in err and len(err.splitlines()) == 1, err
    assert f"cannot write {tmp_path / 'r'}" in err


def test_the_api_refuses_bad_values_by_name(tmp_path):
    family = latent_envs.policy_family("mountaincar", "medium")
    for seed, indices, message in ((0.9, [0], "seed must be an integer"), (0, [0.5], "indices must be integers"),
                                   (0, [2**63], "indices must be a 1-D sequence of integers in")):
        with pytest.raises(ValueError, match=message):
            family.init(seed=seed, indices=indices)
    for kwargs, message in (({"latent_dim": 2.5}, "latent_dim must be an integer"),
                            ({"keep": "0.9"}, "keep must be a finite number"),
                            ({"seed": 0.5}, "seed must be an integer")):
        with pytest.raises(ValueError, match=message):
            pretrain("mountaincar", "small", n=40, out=tmp_path / "r", **kwargs)
    with pytest.raises(TypeError, match="env must be a Gymnasium env or an env id, got NoneType"):
        latent_envs.LatentActionEnv(None, "mountaincar-medium-2d")
    assert not (tmp_path / "r").exists()


def test_empty_or_odd_arguments_are_refused_by_name(random_decoder):
    with pytest.raises(ValueError, match="a task id is a string such as 'HopperJump-v0', got None"):
        latent_envs.find_task(None)
    with pytest.raises(ValueError, match="no tasks given: name at least one of hopper's"):
        latent_envs.load_family("hopper").find_tasks([])
    envs = gym.make_vec("latent_envs/LatentMountainCarStandard-v0", num_envs=2).unwrapped
    with pytest.raises(ValueError, match="episodes"):
        envs.evaluate_codes(np.zeros((1, 2), np.float32), np.array([0]), episodes=0)
    decoder = random_decoder("mountaincar", "small", 2)
    z = torch.zeros((3, 2), requires_grad=True)
    np.testing.assert_array_equal(decoder.decode(z), decoder.decode(np.zeros((3, 2), np.float32)))


def test_a_decoder_that_does_not_fit_in_float16_is_not_saved_as_one(tmp_path, random_decoder):
    decoder = random_decoder("mountaincar", "small", 2)
    decoder.mean[0] = 1e6  # past float16's 65,504
    with pytest.raises(ValueError, match=r"does not fit in float16: mean would not read back"):
        decoder.save(tmp_path / "half", dtype=torch.float16)
    assert not (tmp_path / "half" / CARD).exists()
    decoder.save(tmp_path / "full")  # float32 holds it
    assert latent_envs.load_decoder(tmp_path / "full").mean[0] == 1e6


def test_a_decoder_and_a_dataset_of_one_id_but_other_profiles_say_so(tmp_path):
    run = pendulum_decoder(tmp_path / "run")
    decoder = latent_envs.load_decoder(run)
    other = GymFamily("Pendulum-v1", [-2.0, -2.0, -8.0], [2.0, 2.0, 8.0], [-2.0], [2.0], 200)
    dataset = PolicyDataset(other, "small", 0, 20, 0.9, 3, np.arange(18), np.zeros(20, dtype=np.float32))
    with pytest.raises(ValueError, match="the same id, another env profile"):
        latent_envs.evaluate_latent(decoder, dataset)
    assert gym.spec("Pendulum-v1").max_episode_steps == 200
