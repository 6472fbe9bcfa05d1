import subprocess
import sys
from importlib import resources

import numpy as np
import pytest

import latent_envs
from latent_envs.cli import main
from latent_envs.latent.decoder import CARD, Decoder
from latent_envs.pretraining.dataset import generate_dataset


def test_random_prints_a_table_for_every_task(capsys):
    assert main(["random", "--family", "reacher", "--n", "20", "--quiet"]) == 0
    out = capsys.readouterr().out
    for task in ("ReacherSpeed-v0", "ReacherClockwise-v0", "ReacherCounterClockwise-v0", "ReacherRadial-v0"):
        assert task in out
    assert "env-steps/s" in out


def test_errors_are_reported_not_raised(capsys):
    assert main(["random", "--family", "hopper", "--size", "huge", "--n", "2", "--quiet"]) == 2
    assert "unknown policy size 'huge'" in capsys.readouterr().err


def test_console_script_help_lists_the_commands():
    out = subprocess.run(
        [sys.executable, "-m", "latent_envs.cli", "--help"], capture_output=True, text=True, check=True
    ).stdout
    listed = out.split("{", 1)[1].split("}", 1)[0].split(",")
    assert listed == ["random", "pretrain", "evaluate", "optimize", "grid", "tasks"]
    for command in listed:  # each with its own help line
        assert any(line.split()[:1] == [command] and len(line.split()) > 1 for line in out.splitlines()), command


@pytest.mark.parametrize("option, value", [("--n", "-5"), ("--n", "0"), ("--episodes", "0"), ("--seed", "-1")])
def test_random_refuses_counts_below_one_before_printing(capsys, option, value):
    assert main(["random", "--family", "mountaincar", option, value, "--quiet"]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and f"latent-envs: error: {option} must be at least" in captured.err


def test_tasks_lists_every_task_and_its_latent_twin(capsys):
    assert main(["tasks"]) == 0
    rows = capsys.readouterr().out.splitlines()[1:]
    plain, latent = latent_envs.list_tasks(), latent_envs.list_tasks(latent=True)
    assert len(plain) == len(latent) == len(rows) == 45
    assert [row.split()[:2] for row in rows] == [list(pair) for pair in zip(plain, latent, strict=True)]


def test_evaluate_a_bundled_decoder_writes_outside_the_package(tmp_path, capsys, monkeypatch):
    name = "mountaincar-medium-1d"
    with resources.as_file(resources.files("latent_envs.pretrained") / name) as bundled:
        before = {p.name: p.read_bytes() for p in bundled.iterdir()}
        dataset = generate_dataset("mountaincar", "medium", n=30, seed=0, progress=False).save(tmp_path / "data.npz")
        monkeypatch.chdir(tmp_path)
        for source, out in ((name, tmp_path / "named"), (str(bundled), tmp_path / "runs" / "evaluate" / name)):
            args = ["evaluate", source, "--dataset", str(dataset), "--quiet"]
            assert main(args + (["--out", str(out)] if source == name else [])) == 0
            assert {p.name: p.read_bytes() for p in bundled.iterdir()} == before
            evaluated = Decoder.load(out)
            assert evaluated.card["recovery"]["codes"] == 100 and len(list((out / "plots").glob("*.png"))) == 4
            z = np.linspace(-1, 1, 5)[:, None]
            np.testing.assert_array_equal(evaluated.decode(z), latent_envs.load_decoder(name).decode(z))


def test_evaluate_with_unwritable_plots_fails_before_writing_the_card(tmp_path, capsys, monkeypatch):
    out = tmp_path / "run"
    dataset = generate_dataset("mountaincar", "medium", n=30, seed=0, progress=False).save(tmp_path / "data.npz")
    latent_envs.load_decoder("mountaincar-medium-1d").save(out)
    card = (out / CARD).read_bytes()
    monkeypatch.setattr("latent_envs.pretraining.latent_space.evaluate", lambda *a, **k: pytest.fail("evaluated"))
    assert main(["evaluate", str(out), "--dataset", str(dataset), "--plots", "/proc/x", "--quiet"]) == 2
    assert "/proc/x" in capsys.readouterr().err and (out / CARD).read_bytes() == card


def test_family_and_size_options(capsys, tmp_path):
    assert main(["random", "--family", "reacher", "--size", "small", "--n", "4", "--quiet"]) == 0
    assert "small policies" in capsys.readouterr().out
    with pytest.raises(SystemExit):  # the old spellings are gone
        main(["random", "--env", "reacher", "--policy", "small", "--n", "4", "--quiet"])
    assert "unrecognized arguments: --env reacher --policy small" in capsys.readouterr().err
    assert main(["pretrain", "--out", str(tmp_path / "run"), "--quiet"]) == 2
    assert "pretrain needs --family" in capsys.readouterr().err and not (tmp_path / "run").exists()
    assert main(["pretrain", "--env", "hopper", "--out", str(tmp_path / "run"), "--quiet"]) == 2
    assert "not a registered Gymnasium env" in capsys.readouterr().err


def test_version_and_python_dash_m():
    proc = subprocess.run([sys.executable, "-m", "latent_envs", "--version"], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0 and proc.stdout.strip() == f"latent-envs {latent_envs.__version__}", proc
