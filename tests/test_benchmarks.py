"""The comparison benchmark's records and report, at a tiny budget."""

import importlib.util
import json
from pathlib import Path

import numpy as np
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
    records = [json.loads((tmp_path / "runs" / TASK / f"parameter-pgpe-seed{s}.json").read_text()) for s in (0, 1)]
    target = compare.near_best({"parameter-pgpe": [np.mean(r["final_returns"]) for r in records]})
    steps = compare.steps_to(records, target)
    assert f"| `{TASK}` | {target:.2f} | {compare._median_steps(steps)} |" in table
    assert compare.steps_to([{"curve": [[10, 1.0], [20, 5.0]]}], 4.0)[0] == 20
    assert compare.steps_to([{"curve": [[10, 1.0]]}], 4.0)[0] == np.inf
    assert compare.near_best({"a": [100.0], "b": [50.0]}) == 90.0 and compare.near_best({"a": [-50.0]}) == -55.0
    assert (tmp_path / "report" / f"{TASK.removesuffix('-v0')}.png").stat().st_size > 0
    compare.report(tmp_path / "runs", tmp_path / "one", [TASK], ["parameter-pgpe"], seeds=[1])
    assert f"| `{TASK}` | parameter-pgpe | 1 |" in (tmp_path / "one" / "table.md").read_text()
    with pytest.raises(SystemExit, match="no finished runs of sac"):
        compare.report(tmp_path / "runs", tmp_path / "empty", [TASK], ["sac"])
    assert not (tmp_path / "empty").exists()


def test_an_unknown_method_or_a_foreign_decoder_is_refused(compare):
    with pytest.raises(ValueError, match="unknown method 'a2c'"):
        compare._check(TASK, "a2c")
    with pytest.raises(ValueError, match="a decoder of reacher"):
        compare._check(TASK, "latent-pgpe@reacher-medium-5d")


def test_the_sb3_baselines_have_the_papers_hyper_parameters_and_the_familys_network(compare):
    pytest.importorskip("stable_baselines3")
    import torch

    import latent_envs

    for task in (TASK, "ReacherSpeed-v0"):
        hidden = list(latent_envs.policy_family(latent_envs.find_task(task).family, "medium").hidden)
        for algo in compare.SB3:
            settings = compare.method_settings(task, algo, 1.0)
            assert settings["net_arch"] == hidden and settings["total_timesteps"] == compare.budget(task)
        ppo = compare.method_settings(task, "ppo", 1.0)
        assert ppo["n_steps"] * ppo["n_envs"] == ppo["batch_size"] == 256
    assert compare.method_settings("ReacherSpeed-v0", "ddpg", 1.0)["action_noise_sigma"] == 0.5
    assert compare.method_settings(TASK, "ddpg", 1.0)["action_noise_sigma"] == 0.65
    assert compare.method_settings("ReacherSpeed-v0", "td3", 1.0)["action_noise_sigma"] == 0.75
    assert compare.method_settings(TASK, "sac@large", 1.0)["net_arch"] == [400, 300]

    model = compare.sb3_model("ddpg", "ReacherSpeed-v0", 0, compare.method_settings("ReacherSpeed-v0", "ddpg", 1.0))
    layers = [m for m in model.actor.mu if isinstance(m, torch.nn.Linear)]
    assert [m.out_features for m in layers] == [64, 64, 2]
    assert any(isinstance(m, torch.nn.ELU) for m in model.actor.mu)
    assert model.action_noise._sigma.tolist() == [0.5, 0.5] and model.buffer_size == 50_000


def _record(task, name, seed, curve, final, scale=1.0):
    return {"task": task, "method": name, "seed": seed, "scale": scale, "curve": curve,
            "final_returns": [final] * 3, "env_steps": curve[-1][0], "seconds": 0.0, "settings": {}}


def _write(folder, record):
    path = folder / record["task"] / f"{record['method']}-seed{record['seed']}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record))
    return path


def test_the_table_counts_the_runs_that_reach_the_threshold_and_refuses_mixed_budgets(compare, tmp_path):
    pytest.importorskip("rliable")
    runs = tmp_path / "runs"
    _write(runs, _record(TASK, "ppo", 0, [(100, 0.0), (200, 95.0), (300, 96.0)], 95.0))
    _write(runs, _record(TASK, "ppo", 1, [(100, 91.0), (200, 80.0), (300, 85.0)], 85.0))
    _write(runs, _record(TASK, "ppo", 2, [(100, 0.0), (200, 0.0), (300, 10.0)], 10.0))
    compare.report(runs, tmp_path / "report", [TASK], ["ppo"])
    table = (tmp_path / "report" / "table.md").read_text()
    assert f"| `{TASK}` | ppo | 3 | 63.33 ± 37.93 | 300 | 33% | 2/3: 150 |" in table
    _write(runs, _record(TASK, "ppo", 3, [(1, 0.0)], 0.0, scale=0.01))
    with pytest.raises(SystemExit, match="different budgets"):
        compare.report(runs, tmp_path / "report", [TASK], ["ppo"])


def test_the_same_runs_draw_the_same_figure(compare, tmp_path):
    pytest.importorskip("rliable")
    rng = np.random.default_rng(0)
    for seed in range(8):
        curve = [(100 * (i + 1), float(y)) for i, y in enumerate(np.cumsum(rng.normal(size=5)))]
        _write(tmp_path / "runs", _record(TASK, "ppo", seed, curve, curve[-1][1]))
    figure = f"{TASK.removesuffix('-v0')}.png"
    for folder in ("report", "again"):
        np.random.seed(None)
        compare.report(tmp_path / "runs", tmp_path / folder, [TASK], ["ppo"])
    assert (tmp_path / "again" / figure).read_bytes() == (tmp_path / "report" / figure).read_bytes()


def test_finished_runs_are_skipped_and_runs_with_other_settings_run_again(compare, tmp_path, monkeypatch, capsys):
    out = tmp_path / "runs"
    for seed in (0, 1):
        record = _record(TASK, "parameter-pgpe", seed, [(1, 0.0)], 0.0)
        record["settings"] = compare.method_settings(TASK, "parameter-pgpe", 1.0)
        _write(out, record)

    def no_ray(*args):
        raise RuntimeError("Ray started")

    monkeypatch.setattr(compare, "connect", no_ray)
    compare.run([TASK], ["parameter-pgpe"], [0, 1], out, 1.0, None, None)
    assert "0 runs to do" in capsys.readouterr().out
    record["settings"]["std_init"] = 0.1
    _write(out, record)
    with pytest.raises(RuntimeError, match="Ray started"):
        compare.run([TASK], ["parameter-pgpe"], [0, 1, 2], out, 1.0, None, None)
    assert "2 runs to do in" in (printed := capsys.readouterr().out) and "(1 of them finished with other" in printed


def test_a_smaller_budget_needs_its_own_folder(compare, monkeypatch):
    monkeypatch.setattr("sys.argv", ["compare.py", "--scale", "0.01"])
    with pytest.raises(SystemExit):
        compare.main()


def test_an_off_policy_run_stopped_after_a_checkpoint_resumes_as_if_it_had_never_stopped(compare, tmp_path,
                                                                                          monkeypatch,
                                                                                          no_temp_leftovers):
    """SAC on Ant (MuJoCo contacts, an episode cut mid-way): learnt in checkpointed chunks, or
    stopped after its first checkpoint and resumed by a fresh model, it ends where one ``learn``
    ends, to the bit."""
    pytest.importorskip("stable_baselines3")
    import gymnasium as gym

    import latent_envs

    task = "AntStandard-v0"
    monkeypatch.setattr(compare, "budget", lambda task, scale=1.0: 224)
    for name, value in {"CURVE_POINTS": 1, "CURVE_EPISODES": 1, "FINAL_EPISODES": 1, "CHECKPOINT_STEPS": 128}.items():
        monkeypatch.setattr(compare, name, value)
    straight = compare.sb3_method("sac")(task, 0, tmp_path / "straight", 1.0)

    save = compare.save_sb3_state

    def save_then_stop(*args):
        save(*args)
        raise KeyboardInterrupt

    monkeypatch.setattr(compare, "save_sb3_state", save_then_stop)
    path = tmp_path / task / "sac-seed0.json"
    with pytest.raises(KeyboardInterrupt):
        compare.run_one(task, "sac", 0, str(path), 1.0)
    checkpoint = path.with_suffix("") / compare.CHECKPOINT
    assert compare._saved_state(checkpoint)["counts"]["num_timesteps"] == 128 and not path.exists()
    monkeypatch.setattr(compare, "save_sb3_state", save)
    compare.run_one(task, "sac", 0, str(path), 1.0)
    record = json.loads(path.read_text())
    assert (record["curve"], record["final_returns"], record["env_steps"]) == (
        [list(point) for point in straight[0]], straight[1], straight[2])
    assert not path.with_suffix("").exists()  # the checkpoint goes once the record is written

    settings = compare.sb3_settings("sac", task)
    model = compare.sb3_model("sac", task, 0, settings)
    model.learn(total_timesteps=settings["total_timesteps"])
    env = gym.make(latent_envs.find_task(task).env_id)
    obs, _ = env.reset(seed=compare.EVAL_SEED)
    total, done = 0.0, False
    while not done:
        obs, reward, terminated, truncated, _ = env.step(model.predict(obs, deterministic=True)[0])
        total, done = total + float(reward), terminated or truncated
    assert straight[1] == [total]


def test_a_checkpoint_of_another_run_is_left_a_damaged_one_named_and_a_maze_run_not_checkpointed(compare, tmp_path,
                                                                                                  monkeypatch):
    pytest.importorskip("stable_baselines3")
    import latent_envs

    monkeypatch.setattr(compare, "budget", lambda task, scale=1.0: 64)
    settings = compare.sb3_settings("sac", TASK)
    model = compare.sb3_model("sac", TASK, 0, settings)
    model.learn(total_timesteps=64)
    path, key = tmp_path / compare.CHECKPOINT, compare.checkpoint_key(TASK, 0, settings)
    compare.save_sb3_state(model, path, {**key, "curve": [], "seconds": 1.5})
    other = compare.checkpoint_key(TASK, 1, settings)
    assert compare.checkpoint_seconds(path, key) == 1.5 and compare.checkpoint_seconds(path, other) == 0.0
    fresh = compare.sb3_model("sac", TASK, 0, settings)
    assert compare.load_sb3_state(fresh, path, other) is None and fresh.num_timesteps == 0
    assert compare.load_sb3_state(fresh, path, key)["seconds"] == 1.5 and fresh.num_timesteps == 64
    path.write_bytes(path.read_bytes()[:1000])
    with pytest.raises(ValueError, match="a damaged checkpoint.*remove it to start the run afresh"):
        compare.load_sb3_state(compare.sb3_model("sac", TASK, 0, settings), path, key)
    assert compare.checkpoint_seconds(path, key) == 0.0
    maze = latent_envs.load_family("pointmaze").task_ids[0]
    assert compare.resumable(model) and not compare.resumable(
        compare.sb3_model("sac", maze, 0, compare.sb3_settings("sac", maze)))


def test_an_off_policy_run_whose_folder_another_process_holds_is_refused(compare, tmp_path, monkeypatch):
    pytest.importorskip("stable_baselines3")
    from latent_envs._io import run_lock

    monkeypatch.setattr(compare, "budget", lambda task, scale=1.0: 64)
    with run_lock(tmp_path), pytest.raises(ValueError, match="in use by another latent-envs process"):
        compare.sb3_method("sac")(TASK, 0, tmp_path, 1.0)
    assert not (tmp_path / compare.CHECKPOINT).exists()
