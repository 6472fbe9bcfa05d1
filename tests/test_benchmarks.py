"""The comparison benchmark's records and report, at a tiny budget."""

import importlib.util
import json
from pathlib import Path

import pytest

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
TASK = "MountainCarStandard-v0"


@pytest.fixture(scope="module")
def compare():
    spec = importlib.util.spec_from_file_location("compare", BENCHMARKS / "compare.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_a_run_records_its_curve_final_returns_and_settings(compare, tmp_path):
    path = tmp_path / TASK / "latent-pgpe-seed0.json"
    path.parent.mkdir()
    compare.run_one(TASK, "latent-pgpe", 0, str(path), 0.04)
    record = json.loads(path.read_text())
    assert (record["task"], record["method"], record["seed"]) == (TASK, "latent-pgpe", 0)
    assert len(record["final_returns"]) == compare.FINAL_EPISODES
    assert len(record["curve"]) == compare.generations(TASK, 0.04)
    steps = [x for x, _ in record["curve"]]
    assert steps == sorted(steps) and steps[-1] == record["env_steps"]
    assert record["settings"] == compare.method_settings(TASK, "latent-pgpe", 0.04)
    assert record["settings"]["generations"] == compare.generations(TASK, 0.04)


def test_the_report_draws_the_finished_runs_and_refuses_none(compare, tmp_path):
    pytest.importorskip("rliable")
    for seed in (0, 1):
        path = tmp_path / "runs" / TASK / f"parameter-pgpe-seed{seed}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        compare.run_one(TASK, "parameter-pgpe", seed, str(path), 0.04)
    compare.report(tmp_path / "runs", tmp_path / "report", [TASK], ["parameter-pgpe", "sac"])
    table = (tmp_path / "report" / "table.md").read_text()
    assert f"| `{TASK}` | parameter-pgpe | 2 |" in table and "sac" not in table
    assert (tmp_path / "report" / f"{TASK.removesuffix('-v0')}.png").stat().st_size > 0
    with pytest.raises(SystemExit, match="no finished runs of sac"):
        compare.report(tmp_path / "runs", tmp_path / "empty", [TASK], ["sac"])
    assert not (tmp_path / "empty").exists()


def test_an_unknown_method_or_a_foreign_decoder_is_refused(compare):
    with pytest.raises(ValueError, match="unknown method 'a2c'"):
        compare._check(TASK, "a2c")
    with pytest.raises(ValueError, match="a decoder of reacher"):
        compare._check(TASK, "latent-pgpe@reacher-medium-5d")
