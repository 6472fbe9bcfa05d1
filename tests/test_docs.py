"""The code of README.md and docs/*.md runs as written, at tiny budgets.

Each page's blocks run in order in a folder of their own, so a block may use what an earlier one
made (``runs/...``). ``latent-envs`` commands run in-process with their budget options
overridden (:data:`OPTIONS`); ``optimize`` and ``pretrain`` called from Python get the same
budgets (:func:`tiny_budgets`); a few literal budgets in the Python blocks are shrunk by
:data:`SHRINK`, each of which must still match its page. Benchmark and script commands are
parsed by their own argument parsers, not run: their options must exist and their values parse.
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import json
import re
import runpy
import shlex
import sys
from collections.abc import Iterator
from pathlib import Path

import gymnasium as gym
import pytest

import latent_envs
from latent_envs.cli import main
from latent_envs.envs.catalogue import family_from_json

ROOT = Path(__file__).resolve().parents[1]
PAGES = ["README.md", *sorted(str(p.relative_to(ROOT)) for p in (ROOT / "docs").glob("*.md"))]
FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.M | re.S)

#: options appended to a documented command (the last of an option wins)
OPTIONS = {
    "pretrain": ["--n", "40", "--epochs", "1"],
    "random": ["--n", "100"],
    "grid": ["--seeds", "0", "--generations", "1", "--final-episodes", "1", "--refine", "none"],
}
#: literal budgets of the Python blocks, shrunk: (page, text, replacement)
SHRINK = [
    ("README.md", "indices=range(10_000)", "indices=range(1_000)"),
    ("docs/ray.md", "range(10))", "range(1), generations=1, final_episodes=1)"),  # the runs of the grid command
    ("docs/ray.md", "generations=20)", "generations=1, final_episodes=1)"),
    ("docs/ray.md", "indices=range(1_000_000)", "indices=range(100)"),
    ("docs/ray.md", "n=100_000", "n=40"),
    ("docs/any-env.md", "n=10_000", "n=40"),
    ("docs/any-env.md", "indices=range(256)", "indices=range(8)"),
    ("docs/optimization.md", "for s in range(10)]", "for s in range(2)]"),
]
#: commands shown but not run: installs, the development tools (CI runs them), placeholders, a cluster
SKIP = ("pip ", "python -m ", "latent-envs grid ... ")


def blocks(page: str) -> Iterator[tuple[str, int, str]]:
    """``(language, line, code)`` of every fenced block of ``page``."""
    text = (ROOT / page).read_text()
    for match in FENCE.finditer(text):
        yield match.group(1), text.count("\n", 0, match.start()) + 1, match.group(2)


def commands(code: str) -> list[list[str]]:
    """The command lines of a shell block, continuations joined, comments dropped."""
    return [words for line in code.replace("\\\n", " ").splitlines()
            if (words := shlex.split(line, comments=True)) and not line.lstrip().startswith(SKIP)]


def cases() -> list[tuple[str, int, str, str]]:
    return [(page, line, lang, code) for page in PAGES for lang, line, code in blocks(page)
            if lang in ("python", "bash", "sh", "json")]


def file_name(page: str, line: int) -> str | None:
    """The file a JSON block shows: ``NAME.json`` where the paragraph before it ends "With `NAME.json`:"."""
    before = (ROOT / page).read_text().splitlines()[: line - 1]
    text = " ".join(before[-3:])
    match = re.search(r"`([\w.-]+\.json)`:\s*$", text)
    return match.group(1) if match else None


def tiny_budgets(monkeypatch: pytest.MonkeyPatch) -> None:
    """``optimize`` and ``pretrain``, wherever they are called from, run one generation (without a
    refinement) and one epoch; latent-space evaluations decode a coarse grid; envs outside the
    catalogue are profiled from a few episodes."""
    optimize_module = importlib.import_module("latent_envs.optim.optimize")
    pretrain_module = importlib.import_module("latent_envs.pretraining.pretrain")
    real_optimize, real_pretrain = optimize_module.optimize, pretrain_module.pretrain

    def optimize(*args, **kwargs):
        bound = inspect.signature(real_optimize).bind(*args, **kwargs)
        bound.arguments.update(generations=1, final_episodes=1, curve_episodes=0, warm_start=0, refine="none")
        return real_optimize(*bound.args, **bound.kwargs)

    def pretrain(*args, **kwargs):
        bound = inspect.signature(real_pretrain).bind(*args, **kwargs)
        bound.arguments.update(n=min(bound.arguments.get("n", 40), 40), epochs=1)
        return real_pretrain(*bound.args, **bound.kwargs)

    monkeypatch.setattr(optimize_module, "optimize", optimize)
    monkeypatch.setattr(latent_envs, "optimize", optimize)
    monkeypatch.setattr(pretrain_module, "pretrain", pretrain)
    monkeypatch.setattr(latent_envs, "pretrain", pretrain)
    monkeypatch.setattr(latent_envs.pretraining.latent_space, "GRID_POINTS", {1: 8, 2: 6, 3: 4})
    monkeypatch.setattr(latent_envs.pretraining.latent_space, "RANDOM_CODES", 64)
    monkeypatch.setattr(latent_envs.pretraining.probes, "PROFILE_EPISODES", 2)
    monkeypatch.setattr(latent_envs.pretraining.probes, "PROBE_POLICIES", 8)


class _Parsed(Exception):
    """Raised by a benchmark's parser once it has parsed the documented command line."""


def parse_only(script: Path, argv: list[str], monkeypatch: pytest.MonkeyPatch) -> None:
    real = argparse.ArgumentParser.parse_args

    def parse_args(self, args=None, namespace=None):
        raise _Parsed(real(self, args, namespace))

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", parse_args)
    monkeypatch.setattr(sys, "argv", [str(script), *argv])
    with pytest.raises(_Parsed):
        runpy.run_path(str(script), run_name="__main__")


@pytest.fixture(scope="module")
def folders(tmp_path_factory) -> Iterator[dict[str, Path]]:
    """One working folder per page; a local Ray shut down at the end."""
    yield {page: tmp_path_factory.mktemp(Path(page).stem) for page in PAGES}
    ray = sys.modules.get("ray")
    if ray is not None and ray.is_initialized():
        ray.shutdown()


@pytest.fixture
def forget_new_tasks():
    """The tasks a block registers (``register_task``) are forgotten after it."""
    from latent_envs.envs import catalogue

    before = {t.id for t in catalogue.user_tasks()}
    yield
    for spec in [t for t in catalogue.user_tasks() if t.id not in before]:
        catalogue._USER_TASKS.pop(spec.id)
        for env_id in (spec.env_id, spec.latent_env_id):
            gym.registry.pop(env_id)


@pytest.mark.parametrize(("page", "line", "lang", "code"), cases(), ids=[f"{c[0]}:{c[1]}" for c in cases()])
def test_the_docs_code_runs(page, line, lang, code, folders, monkeypatch, capsys, forget_new_tasks):
    monkeypatch.chdir(folders[page])
    tiny_budgets(monkeypatch)
    if lang == "json":  # data: well-formed, and written where the page names its file
        json.loads(code)
        name = file_name(page, line)
        if name is not None:
            (folders[page] / name).write_text(code)
        return
    if lang == "python":
        if code.lstrip().startswith("import functools") and "from .mujoco import" in code:
            compile(code, f"{page}:{line}", "exec")  # a module template for latent_envs/envs/: it compiles
            return
        for shrunk_page, text, replacement in SHRINK:
            if shrunk_page == page and text in code:
                code = code.replace(text, replacement)
        exec(compile(code, f"{page}:{line}", "exec"), {"__name__": "__docs__"})
        return
    for argv in commands(code):
        if argv[0] == "latent-envs":
            argv = [*argv[1:], *OPTIONS.get(argv[1], []), *([] if argv[1] == "tasks" else ["--quiet"])]
            assert main(argv) == 0, (page, line, argv, capsys.readouterr().err)
        elif argv[0] == "python" and argv[1].endswith(".py"):
            script = ROOT / argv[1]
            assert script.is_file(), f"{page}:{line}: no {argv[1]}"
            parse_only(script, argv[2:], monkeypatch)
        else:
            pytest.fail(f"{page}:{line}: a command the docs test does not know how to run: {shlex.join(argv)}")


def test_every_shrunk_budget_is_still_on_its_page():
    for page, text, _ in SHRINK:
        assert any(text in code for lang, _, code in blocks(page) if lang == "python"), (page, text)


def test_the_example_catalogue_entry_of_adding_a_family_loads():
    (entry,) = [code for lang, _, code in blocks("docs/adding-a-family.md") if lang == "json"]
    family = family_from_json(json.loads(entry))
    assert family.name == "swimmer" and family.observation_dim == 8 and family.task_ids == ("SwimmerForward-v0",)
    assert family.tasks["SwimmerForward-v0"].search["algo"] == "cma"


@pytest.mark.parametrize("family", latent_envs.FAMILY_NAMES)
def test_the_features_table_lists_what_each_family_measures(family):
    text = (ROOT / "docs/tasks.md").read_text()
    (row,) = [line for line in text.splitlines() if line.startswith(f"| {family} |")]
    _, features, joints, _ = row.split("|")[1:]
    listed = set(re.findall(r"`(\w+)`", features))
    listed |= {f"{joint}_{kind}" for joint in re.findall(r"`(\w+)`", joints) for kind in ("pos", "vel")}
    assert listed == set(latent_envs.load_family(family).feature_names())
