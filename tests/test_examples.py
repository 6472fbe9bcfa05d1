"""The examples run, at tiny budgets, and return what they say."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _load(name):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("name, kwargs", [
    ("random_search", {"budget": 4}),
    ("latent_pgpe", {"generations": 3}),
    ("cma_es", {"generations": 2, "popsize": 4}),
    ("sb3_latent", {"algo": "ppo", "steps": 16}),
    ("sb3_latent", {"algo": "sac", "steps": 20}),
])
def test_example_runs_and_returns_a_code_and_its_return(name, kwargs):
    code, ret = _load(name).main(**kwargs)
    assert np.shape(code) == (2,) and np.isfinite(code).all()
    assert np.isfinite(ret) and -100 <= ret <= 100


def test_random_search_is_seeded():
    module = _load("random_search")
    a, b = module.main(budget=3, seed=5), module.main(budget=3, seed=5)
    np.testing.assert_array_equal(a[0], b[0])
    assert a[1] == b[1]


def test_the_maze_trajectory_picture_is_drawn(tmp_path, random_decoder):
    plot_trajectories = _load("maze_trajectories").plot_trajectories
    path = plot_trajectories(random_decoder("pointmaze"), tmp_path / "maze.png", side=2)
    assert path.stat().st_size > 5000
    with pytest.raises(ValueError, match="not of the pointmaze family"):
        plot_trajectories(random_decoder("reacher"), tmp_path / "x.png", side=2)
