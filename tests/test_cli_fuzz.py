"""Every option of every command, given hostile values: the command ends with exit 0 or 2 and a
message, never a traceback, within a time bound."""

import argparse
import random
import signal
from collections.abc import Iterator
from pathlib import Path

import pytest

from latent_envs.cli import build_parser, main

#: a cheap valid command line per command ({tmp}: the test's folder, which also is the working one)
BASE = {
    "random": ["random", "--family", "mountaincar", "--n", "4", "--episodes", "1", "--quiet"],
    "pretrain": ["pretrain", "--family", "mountaincar", "--size", "small", "--n", "24", "--epochs", "1",
                 "--out", "{tmp}/run", "--quiet"],
    "evaluate": ["evaluate", "{tmp}/base", "--box", "1", "--quiet"],
    "optimize": ["optimize", "latent_envs/LatentMountainCarStandard-v0", "--settings", "paper", "--generations", "1",
                 "--final-episodes", "1", "--out", "{tmp}/opt", "--overwrite", "--quiet"],
    "grid": ["grid", "--tasks", "MountainCarStandard-v0", "--generations", "1", "--final-episodes", "1",
             "--settings", "paper", "--out", "{tmp}/grid", "--quiet"],
    "tasks": ["tasks"],
}
BOUNDARY = ["nan", "inf", "-inf", "0", "-1", str(10**30), "1e308", "", "abc", "1.5", "\x00", "x" * 5000]


def random_values(rng: random.Random, k: int) -> list[str]:
    """``k`` random numbers of any size and sign, and random printable strings."""
    values = []
    for _ in range(k):
        kind = rng.randrange(3)
        if kind == 0:
            values.append(str(rng.choice([-1, 1]) * rng.randrange(10 ** rng.randrange(1, 40))))
        elif kind == 1:
            values.append(repr(rng.choice([-1, 1]) * 10 ** rng.uniform(-40, 40)))
        else:
            values.append("".join(rng.choice("abc-:/._0123456789 %{}") for _ in range(rng.randrange(1, 12))))
    return values


def cases() -> list[tuple[str, str, str]]:
    rng = random.Random(0)
    commands = [a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)][0].choices
    out = []
    for command in BASE:
        for action in commands[command]._actions:
            if isinstance(action, argparse._HelpAction) or action.nargs == 0:
                continue
            option = action.option_strings[0] if action.option_strings else action.dest
            out += [(command, option, value) for value in BOUNDARY + random_values(rng, 3)]
    return out


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory) -> Iterator[Path]:
    """A small pretrained run, for evaluate; and a local Ray for the grids, started once."""
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False)
    folder = tmp_path_factory.mktemp("fuzz")
    assert main(["pretrain", "--family", "mountaincar", "--size", "small", "--n", "24", "--epochs", "1",
                 "--out", str(folder / "base"), "--quiet"]) == 0
    yield folder
    ray.shutdown()


def with_value(command: str, option: str, value: str, tmp: Path) -> list[str]:
    argv = [a.replace("{tmp}", str(tmp)) for a in BASE[command]]
    if not option.startswith("-"):  # a positional: the command's first argument after its name
        return [command, value, *argv[2:]] if len(argv) > 1 and not argv[1].startswith("-") else [command, value]
    if option in argv:
        i = argv.index(option)
        return [*argv[: i + 1], value, *argv[i + 2 :]]
    return [*argv, option, value]


def _too_long(signum, frame):
    raise TimeoutError("the command ran past its time bound")


@pytest.mark.parametrize(("command", "option", "value"), cases())
def test_hostile_option_values_end_in_a_message(command, option, value, run_folder, monkeypatch, capsys):
    monkeypatch.chdir(run_folder)
    argv = with_value(command, option, value, run_folder)
    previous = signal.signal(signal.SIGALRM, _too_long)
    signal.alarm(60)
    try:
        code = main(argv)
    except SystemExit as exit:  # argparse's usage errors
        code = exit.code
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
    err = capsys.readouterr().err
    assert code in (0, 2), (argv, code, err)
    assert "Traceback" not in err, err
    if code == 2:
        last = err.strip().splitlines()[-1]
        assert last.startswith(("latent-envs: error: ", "latent-envs ")), err
