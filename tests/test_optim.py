import csv
import json

import numpy as np
import pytest

import latent_envs
from latent_envs.cli import main
from latent_envs.optim import PAPER_SETTINGS, PGPE
from latent_envs.optimize import EVAL_SEED, optimize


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
    result = optimize(generations=12, seed=1, out=tmp_path / "run", final_episodes=20)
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
    a = optimize(generations=3, seed=4, out=tmp_path / "a", final_episodes=2, curve_episodes=1)
    b = optimize(generations=3, seed=4, out=tmp_path / "b", final_episodes=2, curve_episodes=1)
    np.testing.assert_array_equal(a.latent_code, b.latent_code)
    assert a.curve == b.curve


@pytest.mark.parametrize("algo", ["cma", "ppo", "sac"])
def test_optimize_cli_runs_every_algorithm(tmp_path, algo, capsys):
    out = tmp_path / algo
    assert main(["optimize", "--algo", algo, "--generations", "3", "--final-episodes", "2", "--quiet",
                 "--out", str(out)]) == 0
    assert "env steps used" in capsys.readouterr().out
    rows = list(csv.DictReader((out / "curve.csv").read_text().splitlines()))
    assert len(rows) == 3 and all(float(r["env_steps"]) > 0 for r in rows)  # exactly the generations asked
    summary = json.loads((out / "summary.json").read_text())
    assert all(-1 <= a <= 1 for a in summary["action"])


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
    result = optimize("latent_envs/LatentReacherSpeed-v0", generations=2, out=tmp_path, final_episodes=3)
    assert result.decoder == "reacher-medium-5d" and result.latent_code.shape == (5,)
    assert result.env_steps == 2 * 10 * 50  # 2 generations x popsize 10 x 50 steps


def test_the_same_pgpe_searches_raw_policy_weights():
    family = latent_envs.policy_family("mountaincar", "medium")
    es = PGPE(family.init(0, [0])[0], popsize=4, std_init=0.6, center_lr=0.05, seed=0)
    for g in range(2):
        weights = es.ask().astype(np.float32)
        assert weights.shape == (4, family.num_params)
        result = latent_envs.evaluate("MountainCarStandard-v0", weights, seed=g * 4)
        es.tell(result.returns["MountainCarStandard-v0"][:, 0])
    assert es.generation == 2 and np.isfinite(es.center).all()
