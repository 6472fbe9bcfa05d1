import csv
import dataclasses
import json

import gymnasium as gym
import numpy as np
import pytest

import latent_envs
from latent_envs.cli import main
from latent_envs.latent.decoder import load_decoder
from latent_envs.optim import PAPER_SETTINGS, PGPE, SearchSettings, search_settings
from latent_envs.optim.optimize import EVAL_SEED, optimize


def _run(es, fitness, generations):
    for _ in range(generations):
        x = es.ask()
        es.tell(fitness(x))
    return es


@pytest.mark.parametrize("natural", [False, True])
def test_pgpe_finds_a_quadratics_optimum_and_shrinks_sigma(natural):
    target = np.array([1.5, -2.0, 0.5])
    es = PGPE(np.zeros(3), popsize=10, std_init=1.0, center_lr=0.1, center_lr_final=0.05, std_lr=0.1,
              generations=300, natural_gradient=natural, seed=0)
    _run(es, lambda x: -((x - target) ** 2).sum(axis=1), 300)
    assert np.abs(es.center - target).max() < 0.15
    assert es.std.max() < 0.05  # from 1.0
    assert es.best_fitness > -0.05


def test_sigma_learns_from_the_pairs_mean_fitness():
    """At the optimum the pair difference is zero for a symmetric fitness; sigma must still shrink
    (it would not if its gradient used f+ - f-) — and grow on a ridge pointing away."""
    es = _run(PGPE(np.zeros(2), popsize=8, std_init=0.5, center_lr=0.0, std_lr=0.1, seed=1),
              lambda x: -(x**2).sum(axis=1), 100)
    assert es.std.max() < 0.1
    es = _run(PGPE(np.zeros(2), popsize=8, std_init=0.5, center_lr=0.0, std_lr=0.1, seed=1),
              lambda x: (x**2).sum(axis=1), 30)
    assert es.std.min() > 0.5


def test_natural_gradient_changes_the_search_and_best_solution_is_the_evaluated_one():
    def trajectory(natural):
        es = PGPE(np.zeros(2), popsize=4, std_init=0.5, center_lr=0.1, natural_gradient=natural, seed=2)
        return _run(es, lambda x: -((x - 1.0) ** 2).sum(axis=1), 10)

    plain, natural = trajectory(False), trajectory(True)
    assert not np.allclose(plain.std, natural.std)
    es = PGPE(np.zeros(2), popsize=4, std_init=0.5, center_lr=0.1, seed=0)
    x = es.ask()
    fitness = np.array([0.0, 1.0, 0.0, 5.0])  # the best is in the mirrored half
    es.tell(fitness)
    np.testing.assert_allclose(es.best_solution, x[3])
    assert es.best_fitness == 5.0


def test_pgpe_anneals_the_centre_learning_rate_and_is_seeded():
    es = PGPE(np.zeros(1), popsize=2, std_init=1.0, center_lr=0.1, center_lr_final=0.2, generations=11)
    lrs = []
    for _ in range(11):
        lrs.append(es.lr)
        es.ask()
        es.tell([1.0, 0.0])
    np.testing.assert_allclose(lrs, np.linspace(0.1, 0.02, 11))
    a = _run(PGPE(np.zeros(4), popsize=4, std_init=0.3, center_lr=0.05, seed=3), lambda x: x.sum(axis=1), 30)
    b = _run(PGPE(np.zeros(4), popsize=4, std_init=0.3, center_lr=0.05, seed=3), lambda x: x.sum(axis=1), 30)
    np.testing.assert_array_equal(a.center, b.center)
    assert (a.center > 0.5).all()  # climbed the linear slope


def test_pgpe_rejects_bad_use():
    with pytest.raises(ValueError, match="even"):
        PGPE(np.zeros(2), popsize=5, std_init=0.1, center_lr=0.1)
    with pytest.raises(ValueError, match="positive"):
        PGPE(np.zeros(2), popsize=4, std_init=0.0, center_lr=0.1)
    es = PGPE(np.zeros(2), popsize=4, std_init=0.1, center_lr=0.1)
    with pytest.raises(RuntimeError, match="ask"):
        es.tell([0, 0, 0, 0])
    es.ask()
    with pytest.raises(ValueError, match="4 finite"):
        es.tell([0, 0, np.nan, 0])


def test_latent_pgpe_improves_mountain_car_over_its_initial_centre(tmp_path):
    result = optimize(generations=12, seed=1, out=tmp_path / "run", final_episodes=20, settings="paper")
    decoder = latent_envs.load_decoder("mountaincar-medium-2d")
    low, high = decoder.latent_box()
    start = latent_envs.evaluate("MountainCarStandard-v0", decoder.decode((low + high)[None] / 2), episodes=20,
                                 seed=EVAL_SEED).returns["MountainCarStandard-v0"].mean()
    assert result.final_return > start + 20
    assert result.env_steps == result.curve[-1]["env_steps"] > 0
    rows = list(csv.DictReader((tmp_path / "run" / "curve.csv").read_text().splitlines()))
    assert len(rows) == 12 and float(rows[-1]["env_steps"]) == result.env_steps
    saved = np.load(tmp_path / "run" / "solution.npz")
    np.testing.assert_array_equal(saved["params"], decoder.decode(saved["latent_code"]))
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["final_episodes"] == 20
    assert (tmp_path / "run" / "curve.png").stat().st_size > 1000


def test_optimize_is_deterministic_for_a_seed(tmp_path):
    a = optimize(generations=3, seed=4, out=tmp_path / "a", final_episodes=2, curve_episodes=1, warm_start=6)
    b = optimize(generations=3, seed=4, out=tmp_path / "b", final_episodes=2, curve_episodes=1, warm_start=6)
    np.testing.assert_array_equal(a.latent_code, b.latent_code)
    assert a.curve == b.curve


@pytest.mark.parametrize("algo", ["pgpe", "cma"])
def test_a_warm_start_scores_random_codes_first_and_starts_at_the_best(tmp_path, algo, monkeypatch):
    import latent_envs.optim.optimize as module

    starts = []
    runner = getattr(module, f"_{algo}")
    monkeypatch.setattr(module, f"_{algo}", lambda *a: starts.append(a[-2]) or runner(*a))
    result = optimize(algo=algo, generations=2, seed=3, out=tmp_path / algo, final_episodes=2, warm_start=12,
                      settings="paper")
    warm, *search = result.curve
    assert [row["generation"] for row in result.curve] == [0, 1, 2]
    assert warm["env_steps"] > 0 and result.env_steps == search[-1]["env_steps"]
    # the 12 codes: uniform in the action space, seeded by the search's seed, scored after its first episodes
    draws = np.random.default_rng([3, 12]).uniform(-1, 1, (12, 2)).astype(np.float32)
    envs = gym.make_vec("latent_envs/LatentMountainCarStandard-v0", num_envs=4).unwrapped
    scores = envs.evaluate_codes(envs.latent_code(draws), 3 + 4 + np.arange(12)).returns["MountainCarStandard-v0"]
    np.testing.assert_array_equal(starts[0], draws[int(np.argmax(scores[:, 0]))])
    assert warm["best"] == scores.max()
    with pytest.raises(ValueError, match="warm_start needs a search with a starting point"):
        optimize(algo="sac", generations=1, out=tmp_path / "sac", warm_start=4)


def centre_return(task, episodes):
    """The return of the search's start, the centre of the bundled decoder's box, on the final episodes."""
    decoder = latent_envs.load_decoder("mountaincar-medium-2d")
    low, high = decoder.latent_box()
    return latent_envs.evaluate(task, decoder.decode((low + high)[None] / 2), episodes=episodes,
                                seed=EVAL_SEED).returns[task].mean()


@pytest.mark.parametrize("algo, generations", [("cma", 3), ("sac", 3), ("ppo", 4)])
def test_optimize_cli_runs_every_algorithm(tmp_path, algo, generations, capsys, no_temp_leftovers):
    task = "MountainCarHeight-v0"  # the centre's car stands still (return 0); any swing scores
    out = tmp_path / algo
    assert main(["optimize", f"latent_envs/Latent{task}", "--settings", "paper", "--algo", algo,
                 "--generations", str(generations),
                 "--seed", "1", "--final-episodes", "3", "--quiet", "--out", str(out)]) == 0
    assert "env steps used" in capsys.readouterr().out
    rows = list(csv.DictReader((out / "curve.csv").read_text().splitlines()))
    assert len(rows) == generations and all(float(r["env_steps"]) > 0 for r in rows)  # exactly the generations asked
    summary = json.loads((out / "summary.json").read_text())
    assert all(-1 <= a <= 1 for a in summary["action"])
    assert summary["final_return_mean"] > centre_return(task, 3) + 5


def test_optimize_errors_are_clear(capsys):
    assert main(["optimize", "latent_envs/LatentNoSuchTask-v0", "--quiet"]) == 2
    assert "unknown latent task" in capsys.readouterr().err
    with pytest.raises(ValueError, match="unknown algorithm"):
        optimize(algo="adam")
    with pytest.raises(ValueError, match="final_episodes"):
        optimize(final_episodes=0)


def test_paper_settings_cover_every_family():
    assert set(PAPER_SETTINGS) == set(latent_envs.FAMILY_NAMES)
    assert PAPER_SETTINGS["mountaincar"]["popsize"] == 4 and PAPER_SETTINGS["reacher"]["center_lr_final"] == 0.2


def test_optimize_runs_on_reacher_with_its_bundled_decoder(tmp_path):
    result = optimize("latent_envs/LatentReacherSpeed-v0", generations=2, out=tmp_path, final_episodes=3,
                      settings="paper")
    assert result.decoder == "reacher-medium-5d" and result.latent_code.shape == (5,)
    assert result.env_steps == 2 * 10 * 50  # 2 generations x popsize 10 x 50 steps


def test_the_same_pgpe_searches_raw_policy_weights():
    family = latent_envs.policy_family("mountaincar", "medium")
    task = "MountainCarStandard-v0"

    def returns(weights, seed, episodes=1):
        return latent_envs.evaluate(task, weights.astype(np.float32), episodes=episodes, seed=seed).returns[task]

    start = family.init(0, [0])[0]
    es = PGPE(start, popsize=8, std_init=0.3, center_lr=0.1, seed=0)
    for g in range(10):
        weights = es.ask()
        assert weights.shape == (8, family.num_params)
        es.tell(returns(weights, seed=g * 8)[:, 0])
    before, after = (returns(w[None], seed=10**6, episodes=4).mean() for w in (start, es.center))
    assert before < -90 and after > before + 150  # from a car that never reaches the goal to one that does


# -- outputs: validated first, written as they grow, never over another run -------------------------
def no_search(monkeypatch):
    for stage in ("_warm_start", "_pgpe", "_cma"):
        monkeypatch.setattr(f"latent_envs.optim.optimize.{stage}", lambda *a: pytest.fail("searched before failing"))


@pytest.mark.parametrize("out", ["/dev/null", "/proc/x", "/dev/null/x"])
def test_an_unwritable_output_folder_fails_before_the_search(monkeypatch, capsys, out):
    no_search(monkeypatch)
    assert main(["optimize", "--generations", "2", "--quiet", "--out", out]) == 2
    err = capsys.readouterr().err
    assert err.startswith("latent-envs: error:") and out in err


@pytest.mark.parametrize("seed", [-1, 2**31, 2**63 - 2, True, 1.5])
def test_seeds_out_of_range_are_refused_by_name(tmp_path, monkeypatch, seed):
    no_search(monkeypatch)
    with pytest.raises(ValueError, match=r"seed must be an integer from 0 to "):
        optimize(generations=1, seed=seed, out=tmp_path / "run")
    assert not (tmp_path / "run").exists()


def test_the_curve_is_written_every_generation(tmp_path, monkeypatch):
    seen = []
    tell = PGPE.tell

    def spy(self, fitness):
        path = tmp_path / "run" / "curve.csv"
        seen.append(len(path.read_text().splitlines()) - 1 if path.exists() else 0)
        tell(self, fitness)

    monkeypatch.setattr(PGPE, "tell", spy)
    optimize(generations=3, out=tmp_path / "run", final_episodes=1, curve_episodes=0, settings="paper")
    assert seen == [0, 1, 2]  # before each generation's update: the rows of the earlier generations


def test_the_curve_scores_its_solutions_in_batches_on_the_episodes_of_each_rows_seeds(tmp_path, monkeypatch):
    import latent_envs.optim.optimize as module

    settings = RESTARTING.replace(restarts=0, refine="weights", refine_generations=3)
    runs = []
    for batch in (1, 3):  # 8 rows: scored one by one, or in batches of 3, 3 and the last 2 after the search
        monkeypatch.setattr(module, "CURVE_BATCH", batch)
        runs.append(optimize("latent_envs/LatentReacherSpeed-v0", seed=1, out=tmp_path / str(batch),
                             final_episodes=1, curve_episodes=2, settings=settings))
    one_by_one, batched = ([row["solution_return"] for row in run.curve] for run in runs)
    assert len(batched) == 8 and not np.isnan(batched).any() and batched == one_by_one
    env = gym.make_vec("latent_envs/LatentReacherSpeed-v0", num_envs=2).unwrapped  # the last row: the solution
    last = env.evaluate_params(runs[1].params[None], np.array([EVAL_SEED + 1 + 7 * 2]), 2)
    assert batched[-1] == last.returns["ReacherSpeed-v0"].mean()


def test_a_folder_holding_another_run_is_refused_unless_overwrite(tmp_path, capsys):
    out = tmp_path / "run"
    args = ["optimize", "--generations", "1", "--final-episodes", "1", "--quiet", "--out", str(out)]
    assert main(args) == 0
    summary = (out / "summary.json").read_text()
    assert main([*args, "--seed", "1"]) == 2
    assert "holds another run" in capsys.readouterr().err and (out / "summary.json").read_text() == summary
    assert main([*args, "--seed", "1", "--overwrite"]) == 0
    assert json.loads((out / "summary.json").read_text())["seed"] == 1


def test_the_printed_solution_is_the_stored_one(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["optimize", "--generations", "2", "--final-episodes", "1", "--quiet", "--out", str(out)]) == 0
    printed = capsys.readouterr().out.split("latent code ")[1].split(";")[0]
    summary = json.loads((out / "summary.json").read_text())
    assert json.loads(printed) == summary["latent_code"]
    saved = np.load(out / "solution.npz", allow_pickle=False)
    for name in ("latent_code", "action"):
        np.testing.assert_array_equal(np.float32(summary[name]), saved[name])
        assert all(len(repr(v).lstrip("-").replace(".", "").lstrip("0")) <= 10 for v in summary[name])  # no noise


def test_the_curve_shows_the_success_threshold(tmp_path, monkeypatch):
    import gymnasium as gym
    from matplotlib.axes import Axes

    from latent_envs.optim.optimize import plot_curve, success_threshold

    lines = []
    axhline = Axes.axhline
    monkeypatch.setattr(Axes, "axhline", lambda self, y, **kw: lines.append(y) or axhline(self, y, **kw))
    curve = [{"env_steps": 10 * g, "best": g, "mean": g, "solution_return": g} for g in range(3)]
    plot_curve(curve, tmp_path / "a.png", "t", threshold=90.0)
    plot_curve(curve, tmp_path / "b.png", "t")
    assert lines == [90.0]
    # the catalogue's threshold, registered with both ids (Gymnasium's MountainCarContinuous-v0 has 90 too)
    assert success_threshold("latent_envs/MountainCarStandard-v0") == 90.0
    assert gym.spec("MountainCarContinuous-v0").reward_threshold == 90.0
    assert gym.spec("latent_envs/LatentMountainCarStandard-v0").reward_threshold == 90.0
    assert success_threshold("latent_envs/MountainCarSpeed-v0") is None
    lines.clear()
    optimize(generations=1, out=tmp_path / "run", final_episodes=1, curve_episodes=0)
    assert lines == [90.0]


def test_video_of_the_solution(tmp_path, monkeypatch, capsys):
    iio = pytest.importorskip("imageio.v3")
    pytest.importorskip("pygame")
    import gymnasium as gym

    make = gym.make
    monkeypatch.setattr("latent_envs.optim.optimize.gym.make", lambda *a, **kw: make(*a, **kw, max_episode_steps=12))
    video = tmp_path / "solution.gif"
    assert main(["optimize", "--generations", "2", "--final-episodes", "1", "--quiet", "--out",
                 str(tmp_path / "run"), "--video", str(video)]) == 0
    frames = iio.imread(video, index=None)
    assert frames.shape == (13, 400, 600, 3) and frames.std() > 0  # the first observation and 12 steps


@pytest.mark.parametrize("video, message", [("x.avi", "must end in .gif or .mp4"),
                                            ("/proc/x/x.gif", "cannot create the --video folder /proc/x")])
def test_a_bad_video_path_fails_before_the_search(tmp_path, monkeypatch, capsys, video, message):
    no_search(monkeypatch)
    assert main(["optimize", "--quiet", "--out", str(tmp_path / "run"), "--video", str(tmp_path / video)]) == 2
    assert message in capsys.readouterr().err


def test_a_missing_renderer_names_the_extra(tmp_path, monkeypatch, capsys):
    import sys

    no_search(monkeypatch)
    monkeypatch.setitem(sys.modules, "pygame", None)  # `import pygame` fails, as without the package
    assert main(["optimize", "--quiet", "--out", str(tmp_path / "run"), "--video", str(tmp_path / "x.gif")]) == 2
    err = capsys.readouterr().err
    assert "pygame" in err and "pip install 'latent-envs[render]'" in err


def test_a_task_that_cannot_render_fails_before_the_search(tmp_path, monkeypatch, capsys):
    pytest.importorskip("imageio")
    import gymnasium as gym

    class Broken(gym.Wrapper):
        def render(self):
            raise RuntimeError("no OpenGL context")

    make = gym.make
    monkeypatch.setattr("latent_envs.optim.optimize.gym.make", lambda *a, **kw: Broken(make(*a, **kw)))
    no_search(monkeypatch)
    assert main(["optimize", "latent_envs/LatentReacherSpeed-v0", "--quiet", "--out", str(tmp_path / "run"),
                 "--video", str(tmp_path / "x.gif")]) == 2
    err = capsys.readouterr().err
    assert "cannot render" in err and "MUJOCO_GL=egl" in err and "no OpenGL context" in err


# -- search settings: the paper's and the package's defaults ------------------------------------
def test_every_latent_task_has_default_and_paper_settings():
    for task_id in latent_envs.list_tasks():
        task = latent_envs.find_task(task_id)
        default, paper = search_settings(task), search_settings(task, "paper")
        assert paper == SearchSettings(algo="pgpe", **PAPER_SETTINGS[task.family])
        assert default == SearchSettings(**{**latent_envs.load_family(task.family).search, **task.search})
    assert search_settings(latent_envs.find_task("MountainCarStandard-v0"), "paper").popsize == 4
    with pytest.raises(ValueError, match="unknown settings 'fast'"):
        search_settings(latent_envs.find_task("MountainCarStandard-v0"), "fast")


@pytest.mark.parametrize("bad, message", [
    ({"algo": "adam"}, "unknown algorithm 'adam'"),
    ({"popsize": 1}, "popsize must be an integer from 2 to"),
    ({"std_init": 0.0}, "std_init must be a finite number > 0"),
    ({"warm_start": 2, "warm_top": 3}, r"warm_top \(3\) cannot exceed warm_start \(2\)"),
    ({"warm_start": 4, "warm_steps": 0}, "warm_steps must be an integer from 1 to"),
    ({"search_steps": 0}, "search_steps must be an integer from 1 to"),
    ({"algo": "sac", "warm_start": 4}, "warm_start needs a search with a starting point"),
])
def test_bad_search_settings_are_refused_by_name(bad, message):
    with pytest.raises(ValueError, match=message):
        SearchSettings(**bad)
    with pytest.raises(ValueError, match=r"tasks/x.json: unknown search settings \['sigma'\]"):
        SearchSettings.from_mapping({"sigma": 1.0}, "tasks/x.json")


def test_search_counts_may_be_numpy_integers_and_are_stored_as_python_ints():
    settings = SearchSettings(popsize=np.int64(4), generations=np.int32(3))
    assert type(settings.popsize) is int and type(settings.generations) is int
    json.dumps(dataclasses.asdict(settings))  # summary.json holds them
    for bad in (True, 3.0, "3"):
        with pytest.raises(ValueError, match=f"generations must be an integer from 1 to .*, got {bad!r}"):
            SearchSettings(generations=bad)


def test_the_warm_start_scores_its_best_codes_again_and_starts_the_search_at_the_best_of_those(tmp_path, monkeypatch):
    import latent_envs.optim.optimize as module

    starts = []
    monkeypatch.setattr(module, "_cma", lambda *a: starts.append(a[-2]) or a[-2])
    settings = SearchSettings(algo="cma", popsize=4, std_init=0.2, generations=1, warm_start=12, warm_top=3,
                              warm_episodes=2)
    result = optimize(seed=3, out=tmp_path / "run", final_episodes=1, curve_episodes=0, settings=settings)
    draws = np.random.default_rng([3, 12]).uniform(-1, 1, (12, 2)).astype(np.float32)
    envs = gym.make_vec("latent_envs/LatentMountainCarStandard-v0", num_envs=4).unwrapped
    task = "MountainCarStandard-v0"
    once = envs.evaluate_codes(envs.latent_code(draws), 3 + 4 + np.arange(12), 1)
    top = np.argsort(-once.returns[task][:, 0], kind="stable")[:3]
    again = envs.evaluate_codes(envs.latent_code(draws[top]), 3 + 4 + 12 + 2 * np.arange(3), 2)
    np.testing.assert_array_equal(starts[0], draws[top[int(np.argmax(again.returns[task].mean(axis=1)))]])
    assert result.env_steps == once.lengths[task].sum() + again.lengths[task].sum()
    saved = json.loads((tmp_path / "run" / "summary.json").read_text())["settings"]
    assert SearchSettings(**saved) == settings


def test_a_truncated_first_look_scores_the_codes_on_their_first_warm_steps_steps(tmp_path, monkeypatch):
    import latent_envs.optim.optimize as module

    starts = []
    monkeypatch.setattr(module, "_cma", lambda *a: starts.append(a[-2]) or a[-2])
    settings = SearchSettings(algo="cma", popsize=4, std_init=0.2, generations=1, warm_start=12, warm_top=3,
                              warm_episodes=2, warm_steps=30)
    result = optimize(seed=3, out=tmp_path / "run", final_episodes=1, curve_episodes=0, settings=settings)
    draws = np.random.default_rng([3, 12]).uniform(-1, 1, (12, 2)).astype(np.float32)
    envs = gym.make_vec("latent_envs/LatentMountainCarStandard-v0", num_envs=4).unwrapped
    task = "MountainCarStandard-v0"
    look = envs.evaluate_codes(envs.latent_code(draws), 3 + 4 + np.arange(12), 1, max_steps=30)
    assert (look.lengths[task] <= 30).all()
    top = np.argsort(-look.returns[task][:, 0], kind="stable")[:3]
    again = envs.evaluate_codes(envs.latent_code(draws[top]), 3 + 4 + 12 + 2 * np.arange(3), 2)  # whole episodes
    np.testing.assert_array_equal(starts[0], draws[top[int(np.argmax(again.returns[task].mean(axis=1)))]])
    assert result.env_steps == look.lengths[task].sum() + again.lengths[task].sum()
    whole = optimize(seed=3, out=tmp_path / "whole", final_episodes=1, curve_episodes=0,
                     settings=settings.replace(warm_steps=None))
    assert whole.env_steps > result.env_steps  # random Mountain Car codes rarely end before 30 steps


def test_under_a_budget_a_first_look_is_reserved_its_own_steps_not_the_horizon(tmp_path, monkeypatch):
    import latent_envs.optim.optimize as module
    from latent_envs.latent.latent_env import LatentVectorEnv

    looked, evaluate = [], LatentVectorEnv.evaluate_codes
    monkeypatch.setattr(LatentVectorEnv, "evaluate_codes", lambda self, codes, *a, **k: looked.append(len(codes))
                        or evaluate(self, codes, *a, **k))
    monkeypatch.setattr(module, "_cma", lambda *a: a[-2])
    settings = SearchSettings(algo="cma", popsize=8, std_init=0.2, generations=1, warm_start=64, warm_top=4,
                              warm_episodes=1, warm_steps=100)
    # 64 × 100 + 4 × 999 fit in 20,000; whole, 19 first looks do beside the one second look reserved
    for steps, codes in ((100, [64, 4]), (None, [19, 1])):
        looked.clear()
        result = optimize(seed=0, out=tmp_path / f"run{steps}", final_episodes=1, curve_episodes=0, budget=40_000,
                          settings=settings.replace(warm_steps=steps))
        assert looked[:2] == codes and result.env_steps <= 40_000


@pytest.mark.parametrize("algo", ["cma", "pgpe", "sac"])
def test_search_steps_cut_the_generations_episodes_and_nothing_else(tmp_path, algo):
    """A generation's episodes end at ``search_steps``; the warm start, the curve's and the final
    evaluation's run whole episodes, and a budget need only pay for one cut generation."""
    settings = SearchSettings(algo=algo, popsize=4, std_init=0.2, generations=3,
                              **({"warm_start": 8, "warm_top": 2} if algo != "sac" else {}))
    runs = {steps: optimize(seed=1, out=tmp_path / f"run{steps}", final_episodes=2, curve_episodes=1,
                            settings=settings.replace(search_steps=steps)) for steps in (None, 30)}
    whole, cut = runs[None], runs[30]
    generations = slice(1, None) if algo != "sac" else slice(None)
    if algo != "sac":
        assert cut.curve[0] == whole.curve[0]  # the warm start
    spent = np.diff([0] + [row["env_steps"] for row in cut.curve])[generations]
    assert (spent <= 4 * 30).all() and spent.sum() < np.diff([0] + [r["env_steps"] for r in whole.curve]).sum()
    envs = gym.make_vec("latent_envs/LatentMountainCarStandard-v0", num_envs=4).unwrapped
    again = envs.evaluate_params(cut.params[None], np.array([EVAL_SEED]), 2)
    np.testing.assert_array_equal(again.returns["MountainCarStandard-v0"][0], cut.final_returns)
    assert again.lengths["MountainCarStandard-v0"].max() > 30
    bounded = optimize(seed=1, out=tmp_path / "bounded", final_episodes=1, curve_episodes=0, budget=2_000,
                       settings=settings.replace(search_steps=30, generations=100))
    assert bounded.stopped == "budget" and 2_000 - 4 * 30 < bounded.env_steps <= 2_000


def test_under_a_budget_the_warm_start_looks_at_the_codes_its_early_ends_leave_room_for(tmp_path, monkeypatch):
    """Random Hopper codes fall within tens of steps: counted at the whole 1,000 steps each, half
    of a 60,000-step budget pays for 29 first looks beside the one second look the proportions
    reserve; batch after batch, the steps they leave pay for all 200 codes and the 8 second looks."""
    import latent_envs.optim.optimize as module
    from latent_envs.latent.latent_env import LatentVectorEnv

    looked, evaluate = [], LatentVectorEnv.evaluate_codes
    monkeypatch.setattr(LatentVectorEnv, "evaluate_codes", lambda self, codes, *a, **k: looked.append(len(codes))
                        or evaluate(self, codes, *a, **k))
    monkeypatch.setattr(module, "_cma", lambda *a: a[-2])
    settings = SearchSettings(algo="cma", popsize=4, std_init=0.2, generations=1, warm_start=200, warm_top=8,
                              warm_episodes=1)
    bounded = optimize("latent_envs/LatentHopperForward-v0", seed=0, out=tmp_path / "bounded", final_episodes=1,
                       curve_episodes=0, budget=60_000, settings=settings)
    assert looked[0] == 29 and sum(looked[:-1]) == 200 and looked[-1] == 8
    assert bounded.env_steps <= 30_000
    looked.clear()
    free = optimize("latent_envs/LatentHopperForward-v0", seed=0, out=tmp_path / "free", final_episodes=1,
                    curve_episodes=0, settings=settings)
    assert looked == [200, 8]
    np.testing.assert_array_equal(bounded.action, free.action)  # the same codes on the same seeds
    assert bounded.env_steps == free.env_steps


def test_the_default_search_runs_from_the_cli_and_its_arguments_change_it(tmp_path, capsys):
    standard = latent_envs.find_task("MountainCarStandard-v0")  # the quick trial's: a first look, then CMA-ES
    quick = search_settings(standard)
    assert (quick.algo, quick.warm_steps, quick.restarts) == ("cma", 100, 0)
    assert search_settings(standard, "paper").algo == "pgpe"
    task = latent_envs.find_task("MountainCarLeft-v0")
    out = tmp_path / "run"
    assert main(["optimize", task.latent_env_id, "--generations", "2", "--warm-start", "20", "--final-episodes", "1",
                 "--quiet", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["algo"] == search_settings(task).algo == "cma"
    assert SearchSettings(**summary["settings"]) == search_settings(task).replace(generations=2, warm_start=20)
    rows = list(csv.DictReader((out / "curve.csv").read_text().splitlines()))
    restarts = search_settings(task).restarts
    # the warm start, the generations of each search, then the choice of the best solution
    assert [int(r["generation"]) for r in rows] == list(range(1 + 2 * (1 + restarts) + (restarts > 0)))
    assert optimize(algo="ppo", generations=1, out=tmp_path / "ppo", final_episodes=1).settings.warm_start == 0


def test_restarts_search_from_the_next_best_warm_codes_and_keep_the_best_solution(tmp_path, monkeypatch):
    import latent_envs.optim.optimize as module

    calls = []
    cma = module._cma
    monkeypatch.setattr(module, "_cma", lambda *a: calls.append((a[3], a[-2])) or cma(*a))
    chosen = []
    select = module._select
    monkeypatch.setattr(module, "_select", lambda *a: chosen.append(a[2]) or select(*a))
    settings = SearchSettings(algo="cma", popsize=4, std_init=0.2, generations=2, warm_start=12, warm_top=3,
                              warm_episodes=2, restarts=2)
    result = optimize(seed=3, out=tmp_path / "run", final_episodes=1, curve_episodes=0, settings=settings)
    assert [seed for seed, _ in calls] == [3, 4, 5]  # one search per start, each seeded on its own
    assert len({tuple(start) for _, start in calls}) == 3
    # 1 warm start + 3 x 2 generations + the choice of the best solution
    assert [int(row["generation"]) for row in result.curve] == list(range(8))
    envs = gym.make_vec("latent_envs/LatentMountainCarStandard-v0", num_envs=4).unwrapped
    solutions = np.clip(np.asarray(chosen[0], dtype=np.float32), -1, 1)
    scores = envs.evaluate_codes(envs.latent_code(solutions), 3 + 4 + 12 + 3 * 2 + 2 * np.arange(3), 2)
    best = int(np.argmax(scores.returns["MountainCarStandard-v0"].mean(axis=1)))
    np.testing.assert_array_equal(result.action, np.clip(np.float32(chosen[0][best]), -1, 1))
    with pytest.raises(ValueError, match=r"2 restarts need a start each: warm_top >= 3, got 2"):
        settings.replace(warm_top=2)


RESTARTING = SearchSettings(algo="cma", popsize=4, std_init=0.2, generations=3, warm_start=12, warm_top=3,
                            warm_episodes=2, restarts=2)


@pytest.mark.parametrize(("algo", "budget"), [("cma", 1_500), ("cma", 2_500), ("cma", 2_900), ("pgpe", 2_000),
                                              ("sac", 1_000)])
def test_a_budget_is_never_exceeded_and_the_search_stops_with_the_solution_it_holds(tmp_path, algo, budget):
    settings = RESTARTING if algo == "cma" else dataclasses.replace(
        search_settings(latent_envs.find_task("ReacherSpeed-v0"), "paper"), algo=algo, popsize=4, generations=20)
    result = optimize("latent_envs/LatentReacherSpeed-v0", seed=1, out=tmp_path / "run", final_episodes=2,
                      curve_episodes=1, settings=settings, budget=budget)
    assert result.env_steps <= budget and result.stopped == "budget" and result.budget == budget
    assert result.curve[-1]["env_steps"] == result.env_steps
    assert budget - result.env_steps < 4 * 50 * (2 if algo == "cma" else 1)  # no batch would have fitted
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert (summary["budget"], summary["stopped"], summary["env_steps"]) == (budget, "budget", result.env_steps)


@pytest.mark.parametrize("algo", ["pgpe", "cma", "ppo", "sac"])
def test_a_budget_that_pays_for_every_generation_stops_nothing(tmp_path, algo):
    settings = dataclasses.replace(search_settings(latent_envs.find_task("ReacherSpeed-v0"), "paper"), algo=algo,
                                   popsize=4, generations=3)
    result = optimize("latent_envs/LatentReacherSpeed-v0", seed=1, out=tmp_path / "run", final_episodes=1,
                      curve_episodes=0, settings=settings, budget=3 * 4 * 50)
    assert result.stopped is None and len(result.curve) == 3 and result.env_steps == 3 * 4 * 50


def test_a_budget_the_settings_do_not_reach_changes_nothing(tmp_path):
    free = optimize("latent_envs/LatentReacherSpeed-v0", seed=2, out=tmp_path / "a", final_episodes=2,
                    curve_episodes=0, settings=RESTARTING)
    bounded = optimize("latent_envs/LatentReacherSpeed-v0", seed=2, out=tmp_path / "b", final_episodes=2,
                       curve_episodes=0, settings=RESTARTING, budget=10**9)
    assert free.stopped is bounded.stopped is None
    np.testing.assert_array_equal(free.latent_code, bounded.latent_code)
    assert free.env_steps == bounded.env_steps


def test_until_solved_stops_at_the_first_evaluation_that_reaches_the_threshold(tmp_path):
    result = optimize(seed=0, out=tmp_path / "run", final_episodes=5, until_solved=True)
    returns = [row["solution_return"] for row in result.curve]
    assert result.stopped == "solved" and returns[-1] >= 90 and all(r < 90 for r in returns[:-1])
    with pytest.raises(ValueError, match="until_solved needs a reward_threshold"):
        optimize("latent_envs/LatentReacherSpeed-v0", out=tmp_path / "r", until_solved=True)
    with pytest.raises(ValueError, match="until_solved needs a reward_threshold .* and curve_episodes"):
        optimize(out=tmp_path / "c", until_solved=True, curve_episodes=0)


def test_a_budget_below_one_generation_is_refused_naming_the_least(tmp_path, capsys):
    with pytest.raises(ValueError, match=r"budget must pay for one generation: at least 7,992 env steps \(8 episodes"):
        optimize(out=tmp_path / "run", budget=3_000)
    cut = SearchSettings(algo="cma", popsize=2, generations=1, warm_start=4, search_steps=1)
    with pytest.raises(ValueError, match=r"the warm start's first look at a code in half of it: at least 1,998 env"):
        optimize(out=tmp_path / "run", budget=1_000, settings=cut)
    assert optimize(out=tmp_path / "run", budget=1_000, settings=cut.replace(warm_steps=500),
                    final_episodes=1, curve_episodes=0).env_steps <= 1_000
    assert main(["optimize", "--budget", "0", "--out", str(tmp_path / "run"), "--quiet"]) == 2
    assert "budget must be a positive integer" in capsys.readouterr().err
    assert main(["optimize", "latent_envs/LatentReacherSpeed-v0", "--budget", "2000", "--until-solved",
                 "--out", str(tmp_path / "cli"), "--quiet"]) == 2
    assert "until_solved needs a reward_threshold" in capsys.readouterr().err
    assert main(["optimize", "latent_envs/LatentReacherSpeed-v0", "--budget", "2000", "--out", str(tmp_path / "ok"),
                 "--quiet"]) == 0
    assert "env steps used (the budget's end)" in capsys.readouterr().out


class _Quadratic:
    """A stand-in for the latent vector env in the refinement: policy weights scored by ``-|w - target|^2``."""

    task_id, episodes = "quadratic", 1

    def __init__(self, target: np.ndarray):
        self.target, self.steps = target, 0

    def evaluate_params(self, params, seeds, episodes):
        returns = -((np.asarray(params, np.float64) - self.target) ** 2).sum(axis=1)
        self.steps += len(params) * episodes
        return type("Evaluation", (), {"returns": {"quadratic": np.repeat(returns[:, None], episodes, axis=1)},
                                       "lengths": {"quadratic": np.ones((len(params), episodes), int)}})()


@pytest.mark.parametrize("family", latent_envs.FAMILY_NAMES)
def test_the_refinement_keeps_the_papers_step_to_spread_ratio_at_its_smaller_spread(family):
    pgpe = latent_envs.load_family(family).pgpe
    refiner = SearchSettings(refine="weights", refine_generations=7).refiner(pgpe)
    assert (refiner["std_init"], refiner["generations"], refiner["popsize"]) == (0.05, 7, pgpe["popsize"])
    assert refiner["center_lr"] / refiner["std_init"] == pytest.approx(pgpe["center_lr"] / pgpe["std_init"])


@pytest.mark.parametrize("at_optimum", [False, True])
def test_the_refinement_climbs_in_weight_space_and_never_returns_worse_than_its_start(at_optimum):
    from latent_envs.optim.optimize import _Budget, _refine

    target = np.linspace(-1, 1, 12)
    start = (target if at_optimum else target + 1.0).astype(np.float32)
    env, rows = _Quadratic(target), []
    settings = SearchSettings(algo="cma", refine="weights", refine_generations=60, warm_episodes=2)
    pgpe = {"popsize": 10, "std_init": 0.3, "center_lr": 0.1, "std_lr": 0.1, "center_lr_final": 0.1, "generations": 60}
    best, stopped = _refine(env, settings, pgpe, 0, lambda rewards, steps, solution: rows.append(solution),
                            start, _Budget(None, 1, 1))
    assert stopped is None and len(rows) == 61  # 60 generations, then the comparison
    if at_optimum:  # every step away from the optimum is worse: the start is kept
        np.testing.assert_array_equal(best, start)
    else:
        assert ((best - target) ** 2).sum() < 0.5 * ((start - target) ** 2).sum()


@pytest.mark.parametrize(("limit", "generations"), [(13, 0), (14, 1), (28, 2)])
def test_a_budget_that_pays_for_no_refinement_generation_keeps_the_start_unscored(limit, generations):
    """A generation is 10 episodes of one step and the comparison 4: each generation runs only if the
    comparison still fits after it, and with none the start stands without the comparison."""
    from latent_envs.optim.optimize import _Budget, _refine

    env, rows, budget = _Quadratic(np.zeros(4)), [], _Budget(limit, 1, 1)
    settings = SearchSettings(algo="cma", refine="weights", refine_generations=5, warm_episodes=2)
    pgpe = {"popsize": 10, "std_init": 0.3, "center_lr": 0.1, "std_lr": 0.1, "center_lr_final": 0.1, "generations": 5}
    start = np.ones(4, np.float32)
    best, stopped = _refine(env, settings, pgpe, 0, lambda rewards, steps, solution: rows.append(budget.spend(steps)),
                            start, budget)
    assert stopped == "budget" and len(rows) == generations + (generations > 0) and env.steps == budget.used <= limit
    if not generations:
        np.testing.assert_array_equal(best, start)


def test_a_refined_search_runs_from_the_cli_and_a_grid_within_its_budget(tmp_path, capsys):
    settings = RESTARTING.replace(restarts=0, refine="weights", refine_generations=3)
    result = optimize("latent_envs/LatentReacherSpeed-v0", seed=1, out=tmp_path / "run", final_episodes=2,
                      curve_episodes=1, settings=settings)
    assert len(result.curve) == 1 + 3 + 3 + 1  # the warm start, 3 latent and 3 weight generations, the comparison
    stored = np.load(tmp_path / "run" / "solution.npz")
    np.testing.assert_array_equal(stored["params"], result.params)
    budgeted = optimize("latent_envs/LatentReacherSpeed-v0", seed=1, out=tmp_path / "b", final_episodes=2,
                        curve_episodes=0, settings=settings.replace(refine_generations=50), budget=3_500)
    assert budgeted.env_steps <= 3_500 and budgeted.stopped == "budget"
    assert main(["optimize", "latent_envs/LatentReacherSpeed-v0", "--generations", "1", "--warm-start", "8",
                 "--refine", "weights", "--out", str(tmp_path / "cli"), "--quiet"]) == 0
    summary = json.loads((tmp_path / "cli" / "summary.json").read_text())
    assert summary["settings"]["refine"] == "weights"
    from latent_envs.distributed import GridRun

    run = GridRun("ReacherSpeed-v0", refine="weights")
    assert run.name == "ReacherSpeed-default-refine-weights-seed0"
    with pytest.raises(ValueError, match="unknown refinement 'biases'"):
        GridRun("ReacherSpeed-v0", refine="biases")


SAC_REFINED = SearchSettings(algo="cma", popsize=4, generations=1, warm_start=8, warm_steps=100, warm_top=2,
                             warm_episodes=1, refine="sac", refine_steps=60)


def test_the_sac_refinement_starts_from_the_decoded_policy_and_is_seeded(tmp_path, no_temp_leftovers):
    """SAC's first 100 steps collect without training: 60 of them leave its actor the decoded
    policy, read back within float32 rounding; 300 train it, the same on the same seed."""
    pytest.importorskip("stable_baselines3")
    task = "latent_envs/LatentMountainCarStandard-v0"
    kept = optimize(task, seed=2, out=tmp_path / "kept", final_episodes=1, curve_episodes=0, settings=SAC_REFINED)
    decoded = load_decoder("mountaincar-medium-2d").decode(kept.latent_code[None])[0]
    np.testing.assert_allclose(kept.params, decoded, rtol=0, atol=1e-5)
    assert len(kept.curve) == 1 + 1 + 1 + 1  # the warm start, one latent generation, one SAC row, the comparison
    assert kept.curve[2]["env_steps"] - kept.curve[1]["env_steps"] == 60
    runs = [optimize(task, seed=2, out=tmp_path / str(i), final_episodes=1, curve_episodes=0,
                     settings=SAC_REFINED.replace(refine_steps=300)) for i in range(2)]
    assert np.array_equal(runs[0].params, runs[1].params)
    assert not np.allclose(runs[0].params, decoded, atol=1e-3)  # trained: another policy (it won the comparison)


def test_the_sac_refinement_starts_at_its_action_spread_and_compares_its_best_row(tmp_path, monkeypatch,
                                                                                   no_temp_leftovers):
    """``refine_action_std`` is the actor's spread when SAC starts learning (SB3's is about 1);
    ``refine_keep="best"`` adds the best row's actor to the final comparison, after the same SAC."""
    sb3 = pytest.importorskip("stable_baselines3")
    import torch

    from latent_envs.latent.latent_env import LatentVectorEnv

    spreads, compared = [], []
    learn, evaluate = sb3.SAC.learn, LatentVectorEnv.evaluate_params

    def spy_learn(self, *args, **kwargs):
        _, log_std, _ = self.actor.get_action_dist_params(torch.zeros(1, *self.observation_space.shape))
        spreads.append(log_std.exp())
        return learn(self, *args, **kwargs)

    def spy_evaluate(self, params, *args, **kwargs):
        compared.append(len(params))
        return evaluate(self, params, *args, **kwargs)

    monkeypatch.setattr(sb3.SAC, "learn", spy_learn)
    monkeypatch.setattr(LatentVectorEnv, "evaluate_params", spy_evaluate)
    task = "latent_envs/LatentReacherSpeed-v0"  # 50 steps an episode: a row every 200 SAC steps
    settings = SAC_REFINED.replace(refine_steps=1_000, refine_action_std=0.2)
    runs = {keep: optimize(task, seed=1, out=tmp_path / keep, final_episodes=1, curve_episodes=0,
                           settings=settings.replace(refine_keep=keep)) for keep in ("last", "best")}
    assert all(torch.allclose(s, torch.full_like(s, 0.2)) for s in spreads) and len(spreads) == 2
    assert compared[::2] == [2, 3]  # each run's final comparison (then its final evaluation, of one policy)
    assert runs["last"].curve[:-1] == runs["best"].curve[:-1]  # the same SAC rows
    assert runs["best"].curve[-1]["best"] >= runs["last"].curve[-1]["best"]  # the same episodes, one policy more
    untouched = optimize(task, seed=1, out=tmp_path / "sb3", final_episodes=1, curve_episodes=0,
                         settings=SAC_REFINED.replace(refine_steps=1))
    assert not torch.allclose(spreads[-1], torch.full_like(spreads[-1], 0.2)) and untouched.stopped is None
    with pytest.raises(ValueError, match="refine_keep must be one of last, best, got 'first'"):
        SAC_REFINED.replace(refine_keep="first")
    with pytest.raises(ValueError, match="refine_action_std must be a finite number > 0"):
        SAC_REFINED.replace(refine_action_std=0.0)


def test_the_sac_refinement_stops_within_the_budget_and_runs_from_the_cli_and_a_grid(tmp_path):
    pytest.importorskip("stable_baselines3")
    task = "latent_envs/LatentMountainCarStandard-v0"
    result = optimize(task, seed=0, out=tmp_path / "b", final_episodes=1, curve_episodes=0, budget=8_000,
                      settings=SAC_REFINED.replace(refine_steps=100_000))
    assert result.stopped == "budget" and 8_000 - 2 * 999 < result.env_steps <= 8_000  # SAC ran until the
    assert result.curve[-1]["env_steps"] == result.env_steps  # comparison's two episodes would not fit
    assert main(["optimize", task, "--generations", "1", "--warm-start", "8", "--refine", "sac", "--budget", "8000",
                 "--final-episodes", "1", "--out", str(tmp_path / "cli"), "--quiet"]) == 0
    assert json.loads((tmp_path / "cli" / "summary.json").read_text())["settings"]["refine"] == "sac"
    from latent_envs.distributed import GridRun

    assert GridRun("MountainCarHeight-v0", refine="sac").name == "MountainCarHeight-default-refine-sac-seed0"


def test_changed_settings_name_every_setting_that_differs_or_was_dropped():
    from latent_envs.optim.settings import changed_settings

    assert changed_settings({"learning_rate": 1e-4, "use_sde": True}, {"learning_rate": 1e-4}) == [
        "use_sde True -> (none)"]
    assert changed_settings({"popsize": 8}, {"popsize": 10}) == ["popsize 8 -> 10"]
    now = dataclasses.asdict(SearchSettings())
    assert changed_settings({}, now) == []  # a record older than every setting: each at its default
    assert changed_settings({k: v for k, v in now.items() if k != "search_steps"}, now) == []
