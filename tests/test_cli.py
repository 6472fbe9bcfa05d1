import subprocess
import sys

from latent_envs.cli import main


def test_random_prints_a_table_for_every_task(capsys):
    assert main(["random", "--env", "reacher", "--n", "20", "--quiet"]) == 0
    out = capsys.readouterr().out
    for task in ("ReacherSpeed-v0", "ReacherClockwise-v0", "ReacherCounterClockwise-v0", "ReacherRadial-v0"):
        assert task in out
    assert "env-steps/s" in out


def test_errors_are_reported_not_raised(capsys):
    assert main(["random", "--env", "hopper", "--policy", "huge", "--n", "2", "--quiet"]) == 2
    assert "unknown policy size 'huge'" in capsys.readouterr().err


def test_console_script_help_lists_the_commands():
    out = subprocess.run(
        [sys.executable, "-m", "latent_envs.cli", "--help"], capture_output=True, text=True, check=True
    ).stdout
    assert "random" in out and "tasks" in out
