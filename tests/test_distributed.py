import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import latent_envs
from latent_envs.cli import main

ray = pytest.importorskip("ray")

from latent_envs._io import LOCK_NAME, run_lock  # noqa: E402
from latent_envs.distributed import (  # noqa: E402
    RUN_SPEC,
    GridRun,
    PolicyRecipe,
    connect,
    evaluate_sharded,
    generate_dataset_sharded,
    grid,
    parse_seeds,
    run_grid,
)
from latent_envs.optim.optimize import OUTPUTS  # noqa: E402

MC = latent_envs.list_tasks("mountaincar")


@pytest.fixture(scope="module", autouse=True)
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False)
    yield
    ray.shutdown()


def assert_same(got, want):
    assert got.tasks == want.tasks and got.episodes == want.episodes
    assert np.array_equal(got.seed, want.seed)
    for task in want.tasks:
        assert got.returns[task].dtype == want.returns[task].dtype
        assert np.array_equal(got.returns[task], want.returns[task]), task
        assert np.array_equal(got.lengths[task], want.lengths[task]), task


@pytest.mark.parametrize("size, n", [("small", 400), ("medium", 200)])
def test_sharded_evaluate_equals_the_engine_bit_for_bit(size, n):
    recipe = PolicyRecipe("mountaincar", size, 3, range(n))
    want = latent_envs.evaluate(MC, recipe.params(), episodes=2, seed=5, progress=False)
    assert_same(evaluate_sharded(MC, recipe, episodes=2, seed=5, shards=2, progress=False), want)
    assert_same(evaluate_sharded(MC, recipe.params(), episodes=2, seed=5, shards=3, progress=False), want)


@pytest.mark.parametrize("family", ["reacher", "hopper"])
def test_sharded_evaluate_of_a_mujoco_family_and_per_policy_seeds(family):
    tasks = latent_envs.list_tasks(family)
    recipe = PolicyRecipe(family, "medium", 1, [4, 9, 2, 7, 0])
    seeds = np.array([10, 3, 50, 7, 0])
    want = latent_envs.evaluate(tasks, recipe.params(), episodes=2, seed=seeds, progress=False)
    assert_same(evaluate_sharded(tasks, recipe, episodes=2, seed=seeds, shards=2, progress=False), want)


def test_sharded_evaluate_of_a_dataset_and_clear_errors():
    dataset = latent_envs.generate_dataset("mountaincar", "small", n=40, seed=2, progress=False)
    want = latent_envs.evaluate(MC, dataset.params(), progress=False)
    assert_same(evaluate_sharded(MC, dataset, progress=False), want)
    bad = dataset.params()
    bad[7, 3] = np.nan
    with pytest.raises(ValueError, match="row 7"):
        evaluate_sharded(MC, bad, progress=False)
    with pytest.raises(ValueError, match="policies are of mountaincar, the tasks of reacher"):
        evaluate_sharded("ReacherSpeed-v0", dataset, progress=False)
    with pytest.raises(ValueError, match="non-negative integers"):
        PolicyRecipe("mountaincar", "small", 0, [-1])


def test_sharded_dataset_equals_generate_dataset():
    want = latent_envs.generate_dataset("mountaincar", "small", n=4500, seed=1, progress=False)
    got = generate_dataset_sharded("mountaincar", "small", n=4500, seed=1, shards=2, progress=False)
    assert (got.family, got.size, got.seed, got.n, got.keep, got.k) == (want.family, want.size, 1, 4500, 0.9, 15)
    assert np.array_equal(got.indices, want.indices) and np.array_equal(got.novelty, want.novelty)


def test_random_command_on_ray(capsys):
    assert main(["random", "--family", "mountaincar", "--size", "small", "--n", "50", "--ray", "--quiet"]) == 0
    assert "MountainCarHeight-v0" in capsys.readouterr().out


def test_without_ray_the_error_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(ValueError, match=r"this needs Ray: pip install 'latent-envs\[ray\]'"):
        connect()


def test_parse_seeds():
    assert parse_seeds(["0-3", "7", "2"]) == [0, 1, 2, 3, 7]
    for wrong in ("a", "3-1", "-2", "1-", "\u0663"):  # U+0663 is a digit to str.isdigit, not to int()
        with pytest.raises(ValueError, match="ranges like 0-9"):
            parse_seeds([wrong])
    with pytest.raises(ValueError, match="a grid takes at most 10,000 seeds; 0-100000000000 gives more"):
        parse_seeds(["0-100000000000"])
    with pytest.raises(ValueError, match="seeds must be below 2"):
        parse_seeds([str(2**63)])


def mtimes(folder: Path) -> dict[str, float]:
    return {str(f.relative_to(folder)): f.stat().st_mtime_ns for f in sorted(folder.rglob("*")) if f.is_file()}


TINY = {"generations": 2, "final_episodes": 2, "curve_episodes": 0, "settings": "paper"}


def test_a_sharded_dataset_larger_than_memory_is_refused_before_ray_starts(monkeypatch):
    import latent_envs.distributed as distributed

    monkeypatch.setattr(distributed, "connect", lambda *a, **k: pytest.fail("Ray was asked for"))
    with pytest.raises(ValueError, match="the action signatures of 1,000,000,000 policies would need .* more than"):
        generate_dataset_sharded("mountaincar", "medium", n=10**9, seed=0)


def test_grid_runs_once_and_skips_finished_runs(tmp_path, capsys):
    out = tmp_path / "grid"
    args = ["grid", "--tasks", "MountainCarStandard-v0", "latent_envs/LatentMountainCarLeft-v0", "--seeds", "0-1",
            "--generations", "2", "--final-episodes", "2", "--settings", "paper", "--out", str(out), "--quiet"]
    assert main(args) == 0
    assert "4 runs in" in capsys.readouterr().out.splitlines()[-1]
    runs = grid(["MountainCarStandard-v0", "MountainCarLeft-v0"], None, [0, 1], generations=2, final_episodes=2,
                settings="paper")
    names = sorted(r.name for r in runs)
    assert sorted(p.name for p in out.iterdir()) == names
    for name in names:
        assert all((out / name / f).is_file() for f in (*OUTPUTS, RUN_SPEC))
    before = mtimes(out)
    outcomes = run_grid(runs, out, progress=False)
    assert [o.status for o in outcomes] == ["skipped"] * 4 and mtimes(out) == before
    assert outcomes[0].summary["env_id"] == "latent_envs/LatentMountainCarStandard-v0"
    # a run without all its outputs (as if killed) runs again, alone
    (out / "MountainCarLeft-paper-seed1" / "curve.png").unlink()
    outcomes = run_grid(runs, out, progress=False)
    assert {o.folder.name: o.status for o in outcomes} == {
        "MountainCarStandard-paper-seed0": "skipped", "MountainCarStandard-paper-seed1": "skipped",
        "MountainCarLeft-paper-seed0": "skipped", "MountainCarLeft-paper-seed1": "finished"}
    after = mtimes(out)
    assert {k for k in after if after[k] != before.get(k)} <= {
        f"MountainCarLeft-paper-seed1/{f}" for f in (*OUTPUTS, RUN_SPEC, ".latent-envs.lock")}
    # other settings in the same folder: refused before anything runs
    with pytest.raises(ValueError, match="holds another run"):
        run_grid(grid(["MountainCarLeft-v0"], seeds=[0], generations=3, final_episodes=2, settings="paper"), out)


def test_a_finished_run_whose_settings_name_now_means_other_settings_is_not_taken_as_finished(tmp_path):
    out, runs = tmp_path / "grid", grid(["MountainCarStandard-v0"], seeds=[0], **TINY)
    assert [o.status for o in run_grid(runs, out, progress=False)] == ["finished"]
    summary = out / runs[0].name / "summary.json"
    ran = json.loads(summary.read_text())
    ran["settings"]["std_init"] = 0.25  # as if run under an older release's paper settings
    summary.write_text(json.dumps(ran))
    with pytest.raises(ValueError, match=r"ran with other search settings than 'paper' gives now "
                                         r"\(std_init 0.25 -> 0.6\)"):
        run_grid(runs, out, progress=False)
    assert [o.status for o in run_grid(runs, out, progress=False, overwrite=True)] == ["finished"]
    assert [o.status for o in run_grid(runs, out, progress=False)] == ["skipped"]


def test_an_overwritten_run_stopped_before_it_starts_is_not_taken_for_the_old_one(tmp_path, monkeypatch):
    import latent_envs.distributed as distributed

    out, runs = tmp_path / "grid", grid(["MountainCarStandard-v0"], seeds=[0], **TINY)
    assert [o.status for o in run_grid(runs, out, progress=False)] == ["finished"]
    other = grid(["MountainCarStandard-v0"], seeds=[0], **{**TINY, "final_episodes": 3})

    def stopped(function):  # the driver stops once the settings are written, before any run starts
        raise KeyboardInterrupt

    monkeypatch.setattr(distributed, "_remote", stopped)
    with pytest.raises(KeyboardInterrupt):
        run_grid(other, out, progress=False, overwrite=True)
    folder = out / other[0].name
    assert json.loads((folder / RUN_SPEC).read_text())["final_episodes"] == 3
    assert not any((folder / name).exists() for name in OUTPUTS)  # the old run's outputs are gone
    monkeypatch.undo()
    outcomes = run_grid(other, out, progress=False)
    assert [o.status for o in outcomes] == ["finished"] and outcomes[0].summary["final_episodes"] == 3


def test_a_grid_leaves_a_run_another_process_holds_untouched(tmp_path):
    out, runs = tmp_path / "grid", grid(["MountainCarStandard-v0"], seeds=[0], **TINY)
    assert [o.status for o in run_grid(runs, out, progress=False)] == ["finished"]
    folder, other = out / runs[0].name, grid(["MountainCarStandard-v0"], seeds=[0], **{**TINY, "final_episodes": 3})
    with run_lock(folder), pytest.raises(ValueError, match="is in use by another latent-envs process"):
        before = mtimes(out)  # the lock file's own time set
        run_grid(other, out, progress=False, overwrite=True)
    assert mtimes(out) == before and all((folder / name).exists() for name in OUTPUTS)


def test_damaged_grid_records_are_named_or_run_again(tmp_path):
    out, runs = tmp_path / "grid", grid(["MountainCarStandard-v0"], seeds=[0], **TINY)
    assert [o.status for o in run_grid(runs, out, progress=False)] == ["finished"]
    folder = out / runs[0].name
    (folder / "summary.json").write_text('{"settings": ')  # a damaged output: the run is unfinished
    assert [o.status for o in run_grid(runs, out, progress=False)] == ["finished"]
    assert json.loads((folder / "summary.json").read_text())["settings"]["algo"] == "pgpe"
    (folder / RUN_SPEC).write_text("[" * 100_000)
    with pytest.raises(ValueError, match=rf"{RUN_SPEC}: grid run's settings is corrupt \(nested too deeply\); "
                                         r"pass overwrite \(--overwrite\) to run it again"):
        run_grid(runs, out, progress=False)
    assert [o.status for o in run_grid(runs, out, progress=False, overwrite=True)] == ["finished"]
    with pytest.raises(FileNotFoundError, match="no decoder at"):
        run_grid(grid(["MountainCarStandard-v0"], seeds=[0], decoder=str(tmp_path / "none"), **TINY), out)


def test_grid_runs_are_checked_before_anything_runs(tmp_path):
    with pytest.raises(ValueError, match="unknown algorithm 'adam'"):
        grid(["MountainCarStandard-v0"], ["adam"])
    with pytest.raises(ValueError, match="unknown latent task"):
        GridRun("NoSuchTask-v0")
    with pytest.raises(ValueError, match="same folder name: MountainCarStandard-default-seed0"):
        run_grid([GridRun("MountainCarStandard-v0"), GridRun("latent_envs/LatentMountainCarStandard-v0")],
                 tmp_path / "grid")
    assert not (tmp_path / "grid").exists()


def test_a_grid_run_of_any_env_needs_its_decoder_and_is_named_by_both():
    with pytest.raises(ValueError, match="unknown latent task 'Pendulum-v1'"):
        GridRun("Pendulum-v1")
    run = GridRun("Pendulum-v1", decoder="runs/pendulum", seed=2, warm_start=20)
    assert run.env_id == "Pendulum-v1" and run.name == "Pendulum-v1-pendulum-default-seed2"


def test_a_failed_run_is_reported_and_the_others_finish(tmp_path):
    runs = [GridRun("MountainCarStandard-v0", decoder="hopper-medium-5d", **TINY),  # a decoder of another family
            GridRun("MountainCarSpeed-v0", **TINY)]
    first, second = run_grid(runs, tmp_path, progress=False)
    assert first.status == "failed" and "hopper" in first.error, first.error
    assert second.status == "finished" and second.summary["final_episodes"] == 2


KILLED_GRID = """
import sys
from latent_envs.distributed import grid, run_grid
runs = grid(["MountainCarStandard-v0"], seeds=[0, 1, 2], generations=2, final_episodes=2, curve_episodes=0,
            settings="paper")
run_grid(runs, sys.argv[1], num_cpus=1, progress=False)  # one CPU: one run after the other
"""


def session_members(sid: int) -> list[int]:
    """The live (not zombie) processes of session ``sid``."""
    members = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            state, _, _, session = stat.read_text().rsplit(")", 1)[1].split()[:4]
        except (OSError, ValueError):
            continue
        if int(session) == sid and state != "Z":
            members.append(int(stat.parent.name))
    return members


def kill_session(sid: int) -> None:
    """SIGKILL every process of session ``sid`` and wait until they are gone (their locks released)."""
    deadline = time.monotonic() + 10
    while members := session_members(sid):
        assert time.monotonic() < deadline, f"processes {members} outlived SIGKILL"
        for pid in members:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        time.sleep(0.05)


def kill_lock_holders(out: Path) -> None:
    """SIGKILL the processes that hold a run folder's lock under ``out`` (a killed driver's Ray
    workers live in sessions of their own) and wait until every lock is free."""
    import fcntl

    deadline = time.monotonic() + 10
    for lock in out.glob(f"*/{LOCK_NAME}"):
        with open(lock, "a+") as f:
            while True:
                try:
                    fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    break
                except BlockingIOError:
                    assert time.monotonic() < deadline, f"{lock} stayed locked"
                    f.seek(0)
                    with contextlib.suppress(ValueError, ProcessLookupError):
                        os.kill(int(f.read().strip()), signal.SIGKILL)
                    time.sleep(0.05)


def test_a_killed_grid_resumes_only_its_unfinished_runs(tmp_path):
    out = tmp_path / "grid"
    runs = grid(["MountainCarStandard-v0"], seeds=[0, 1, 2], **TINY)
    proc = subprocess.Popen([sys.executable, "-c", KILLED_GRID, str(out)], start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    def finished() -> set[str]:
        return {r.name for r in runs if all((out / r.name / f).exists() for f in OUTPUTS)}

    try:
        deadline = time.monotonic() + 40
        while not finished():
            assert proc.poll() is None and time.monotonic() < deadline, "the grid ended or stalled before the kill"
            time.sleep(0.02)
    finally:
        kill_session(proc.pid)  # the driver, its local Ray and its workers (in process groups of their own)
        proc.wait()
        kill_lock_holders(out)
    done = finished()
    assert 0 < len(done) < len(runs)
    before = {name: mtimes(out / name) for name in done}
    outcomes = run_grid(runs, out, progress=False)
    assert {o.folder.name: o.status for o in outcomes} == {
        r.name: "skipped" if r.name in done else "finished" for r in runs}, [o.error for o in outcomes]
    assert {name: mtimes(out / name) for name in done} == before
    assert finished() == {r.name for r in runs}


def descendants(pid: int) -> set[int]:
    """The live processes descended from ``pid`` (Ray's workers start sessions of their own)."""
    parent: dict[int, int] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            state, ppid = stat.read_text().rsplit(")", 1)[1].split()[:2]
        except (OSError, ValueError):
            continue
        if state != "Z":
            parent[int(stat.parent.name)] = int(ppid)
    found, frontier = set(), {pid}
    while frontier:
        frontier = {child for child, p in parent.items() if p in frontier} - found
        found |= frontier
    return found


def _default_sigint() -> None:
    """In a child, before it runs: SIGINT's default action, so that Python raises KeyboardInterrupt
    there even when the tests run as a background job (whose shell ignores SIGINT)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_grid_stopped_by_a_signal_shuts_its_local_ray_down(tmp_path, sig):
    out = tmp_path / "grid"
    proc = subprocess.Popen(
        [sys.executable, "-m", "latent_envs", "grid", "--tasks", "MountainCarStandard-v0", "--seeds", "0-1",
         "--generations", "1000", "--settings", "paper", "--num-cpus", "2", "--out", str(out), "--quiet"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,  # kill_session's
        preexec_fn=_default_sigint)
    try:
        deadline = time.monotonic() + 60
        def held_by_a_worker(folder: Path) -> bool:  # the driver locks each folder too, before Ray starts
            lock = folder / LOCK_NAME
            return lock.exists() and lock.read_text().strip() not in ("", str(proc.pid))

        while len(list(out.glob(f"*/{RUN_SPEC}"))) < 2 or not any(  # Ray is up and its workers hold the runs
                held_by_a_worker(p) for p in out.iterdir()):
            assert proc.poll() is None and time.monotonic() < deadline, "the grid ended or stalled"
            time.sleep(0.1)
        ray_processes = descendants(proc.pid)
        assert len(ray_processes) >= 4  # Ray's servers, agents and two workers
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)  # a loaded machine takes tens of seconds to stop Ray
    finally:
        if proc.poll() is None:
            kill_session(proc.pid)
    assert proc.returncode == 128 + sig, err
    assert err.strip().splitlines()[-1] == ("latent-envs: terminated" if sig == signal.SIGTERM
                                            else "latent-envs: interrupted"), err
    assert "Traceback" not in err and "SIGTERM received" not in err, err
    deadline = time.monotonic() + 30
    while left := ray_processes & descendants(1):
        assert time.monotonic() < deadline, f"Ray processes {sorted(left)} outlived the grid"
        time.sleep(0.2)


def test_a_grid_folder_written_before_the_budget_fields_holds_the_same_run(tmp_path):
    from dataclasses import asdict

    from latent_envs.distributed import RUN_SPEC, GridRun, _finished

    run = GridRun("latent_envs/LatentMountainCarLeft-v0", seed=1)
    older = {k: v for k, v in asdict(run).items() if k not in ("budget", "until_solved")}
    (tmp_path / RUN_SPEC).write_text(json.dumps(older))
    assert _finished(tmp_path, run, overwrite=False) is False  # the same run, not finished: no error
    with pytest.raises(ValueError, match="holds another run"):
        _finished(tmp_path, GridRun("latent_envs/LatentMountainCarLeft-v0", seed=1, budget=50_000), overwrite=False)
