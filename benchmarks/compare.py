"""The paper's comparison (its Q3, Fig. 4 and 5): learning curves of Latent PGPE against parameter-space baselines.

Methods, on each task, at the budget of the family's Latent PGPE (generations x popsize x horizon):

- ``latent-pgpe``: Latent PGPE on the task's bundled decoder with the paper's settings
  (``latent-envs optimize --settings paper``); ``latent-pgpe@<decoder>`` on another decoder (the
  latent dimension's effect); ``latent-default``: the package's default search of the task
  (``latent-envs optimize``: a warm start, then CMA-ES, at its own budget);
- ``parameter-pgpe``: the same PGPE on the weights of a Medium policy, started at one U[-1, 1) policy;
- ``ppo``, ``sac``, ``td3``, ``ddpg``: Stable-Baselines3 on the plain task env with the paper's
  hyper-parameters (appendix "Baseline Hyperparameters", :func:`sb3_settings`) and networks of the
  family's Medium policy shape (ELU); ``sac@large`` (any of the four, any policy size) with
  another shape. The paper ran each baseline at its best-performing size, which it does not name.

Every run records its learning curve, the return of its current solution on 10 fresh episodes
against the env steps used (PGPE: after every generation; SB3: every ``budget / 50`` steps, its
deterministic policy), and a final return on 100 episodes (seeds from 2^31). Each run is one Ray
task writing one JSON file, ``OUT/<task>/<method>-seed<S>.json`` (``OUT``: ``benchmarks/results/compare``,
kept in the repository, so the report is remade from them), atomically, with the settings it
ran with; finished runs are skipped, so the benchmark resumes (a run killed mid-way starts again,
and so does a run whose settings have changed since, e.g. the defaults or the budget). An
off-policy SB3 run (SAC, TD3, DDPG; not on a point maze, see :func:`resumable`) saves a checkpoint
every 20,000 env steps, ``OUT/<task>/<method>-seed<S>/sb3-checkpoint.safetensors`` (safetensors and
JSON, no pickle), and a killed run resumes from it exactly (SB3 runs on CPU): the same records as a
run that never stopped. The run locks its folder meanwhile: a second process on the same run is refused.
The figures and the table come from the finished runs: per task, mean and 95% confidence
interval over seeds (stratified bootstrap of ``rliable``) of the curves, interpolated on the env
steps of all their points from the step at which every run has its first point (after a warm
start) and extended at their final evaluation (as the paper does); the table gives the final
return, the mean env steps used, the success rate (where the task sets a threshold), how many
runs' curves reach the threshold, with their median env steps to it, and each method's env steps
to 90% of the best final return of any method on the task (median over seeds, the runs that never
get there counted), with the fastest method per task. The curves' env-steps axis is logarithmic.

    python benchmarks/compare.py --tasks MountainCarStandard-v0 --methods latent-pgpe ppo --seeds 0-2
    python benchmarks/compare.py --report docs/compare      # figures + table of the finished runs
    python benchmarks/compare.py --scale 0.01 --out /tmp/check --seeds 0   # a quick check, elsewhere
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from collections.abc import Callable
from operator import attrgetter
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

import latent_envs
from latent_envs._io import LOCK_NAME, atomic_write, run_lock
from latent_envs.distributed import connect, parse_seeds
from latent_envs.optim import PAPER_SETTINGS, PGPE, search_settings
from latent_envs.optim.optimize import EVAL_SEED, _quiet, optimize
from latent_envs.optim.settings import changed_settings

PAPER_TASKS = ("MountainCarStandard-v0", "MountainCarLeft-v0", "MountainCarSpeed-v0", "MountainCarHeight-v0",
               "ReacherSpeed-v0", "ReacherClockwise-v0", "ReacherCounterClockwise-v0", "ReacherRadial-v0")
LOCOMOTION_TASKS = ("HopperForward-v0", "HopperBackward-v0", "HopperStandstill-v0", "HopperJump-v0",
                    "HalfCheetahForward-v0", "HalfCheetahBackward-v0", "HalfCheetahFrontflip-v0",
                    "HalfCheetahBackflip-v0")  # in no figure of the paper
ZOO_FAMILIES = ("swimmer", "walker2d", "ant", "inverteddoublependulum", "pusher")
ZOO_TASKS = tuple(task for family in ZOO_FAMILIES for task in latent_envs.load_family(family).task_ids)  # in no paper
TASK_GROUPS = {"paper": PAPER_TASKS, "locomotion": LOCOMOTION_TASKS, "zoo": ZOO_TASKS}
METHODS = ("latent-pgpe", "latent-default", "parameter-pgpe", "ppo", "sac", "td3", "ddpg")
CURVE_EPISODES, FINAL_EPISODES, CURVE_POINTS = 10, 100, 50
KEPT = "benchmarks/results/compare"  # the records kept in the repository
Curve = list[tuple[int, float]]


def generations(task: str, scale: float) -> int:
    """The family's PGPE generations at the paper's settings, times ``scale`` (at least 1)."""
    return max(1, round(PAPER_SETTINGS[latent_envs.find_task(task).family]["generations"] * scale))


def budget(task: str, scale: float = 1.0) -> int:
    """The env steps of the family's Latent PGPE (generations x popsize x horizon; an upper bound, as
    episodes may end early), times ``scale``."""
    family = latent_envs.find_task(task).family
    return (generations(task, scale) * PAPER_SETTINGS[family]["popsize"]
            * latent_envs.load_family(family).max_episode_steps)


def _returns(task: str, params: np.ndarray, policy: latent_envs.MLPPolicyFamily, episodes: int, seed: int) -> float:
    return float(latent_envs.evaluate(task, params[None].astype(np.float32), policy=policy, episodes=episodes,
                                      seed=seed).returns[task].mean())


# -- the methods: each returns (curve, final returns, env steps used) -----------------------------
def latent_search(task: str, seed: int, folder: Path, scale: float, decoder: str | None = None,
                  settings: str = "paper") -> tuple[Curve, list[float], int]:
    planned = search_settings(latent_envs.find_task(task), settings).generations
    result = optimize(latent_envs.find_task(task).latent_env_id, decoder, generations=max(1, round(planned * scale)),
                      seed=seed, out=folder, final_episodes=FINAL_EPISODES, curve_episodes=CURVE_EPISODES,
                      progress=False, overwrite=True, settings=settings)
    curve = [(int(row["env_steps"]), float(row["solution_return"])) for row in result.curve]
    return curve, result.final_returns.tolist(), result.env_steps


def parameter_pgpe(task: str, seed: int, folder: Path, scale: float) -> tuple[Curve, list[float], int]:
    family_name = latent_envs.find_task(task).family
    policy = latent_envs.policy_family(family_name, "medium")
    settings = {k: v for k, v in PAPER_SETTINGS[family_name].items() if k != "generations"}
    es = PGPE(policy.init(seed, [0])[0], **settings, generations=generations(task, scale), seed=seed)
    used, curve = 0, []
    for g in range(es.generations):
        result = latent_envs.evaluate(task, es.ask().astype(np.float32), policy=policy,
                                      seed=seed * 10**6 + g * es.popsize)
        es.tell(result.returns[task][:, 0])
        used += int(result.lengths[task].sum())
        curve.append((used, _returns(task, es.center, policy, CURVE_EPISODES,
                                     EVAL_SEED + FINAL_EPISODES + g * CURVE_EPISODES)))
    final = latent_envs.evaluate(task, es.center[None].astype(np.float32), policy=policy, episodes=FINAL_EPISODES,
                                 seed=EVAL_SEED).returns[task][0]
    return curve, final.tolist(), used


def sb3_settings(algo: str, task: str, scale: float = 1.0, size: str = "medium") -> dict:
    """The SB3 hyper-parameters of ``algo`` on ``task``, recorded with each run: the paper's
    (appendix "Baseline Hyperparameters": MC's, and on Reacher DDPG's noise σ 0.5; SB3's defaults
    where it names none), a network of the family's ``size`` policy shape with ELU, 8 envs for PPO
    (so that a rollout of 32 steps fills its batch of 256) and the budget of :func:`budget`."""
    family = latent_envs.find_task(task).family
    common = {"net_arch": list(latent_envs.policy_family(family, size).hidden), "activation": "elu",
              "total_timesteps": budget(task, scale), "n_envs": 8 if algo == "ppo" else 1}
    if algo == "ppo":
        return {**common, "learning_rate": 1e-4, "n_steps": 32, "batch_size": 256, "n_epochs": 4, "gae_lambda": 0.9,
                "clip_range": 0.1, "ent_coef": 0.1, "vf_coef": 0.19, "max_grad_norm": 5.0, "use_sde": True}
    if algo == "sac":
        return {**common, "tau": 0.01, "train_freq": 32, "gradient_steps": 32, "ent_coef": 0.1, "buffer_size": 50_000,
                "use_sde": True}
    sigma = {"td3": 0.75, "ddpg": 0.5 if family == "reacher" else 0.65}[algo]
    return {**common, "action_noise_sigma": sigma, **({"buffer_size": 50_000} if algo == "ddpg" else {})}


def sb3_model(algo: str, task: str, seed: int, settings: dict) -> object:
    """The SB3 model of ``algo`` with ``settings`` (:func:`sb3_settings`) on ``task``'s plain env."""
    import stable_baselines3 as sb3
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.noise import NormalActionNoise

    kwargs = {k: v for k, v in settings.items() if k not in ("net_arch", "activation", "total_timesteps", "n_envs",
                                                             "action_noise_sigma")}
    env = make_vec_env(latent_envs.find_task(task).env_id, n_envs=settings["n_envs"], seed=seed)
    if "action_noise_sigma" in settings:
        dim = env.action_space.shape[0]
        kwargs["action_noise"] = NormalActionNoise(np.zeros(dim), settings["action_noise_sigma"] * np.ones(dim))
    arch = {"net_arch": settings["net_arch"], "activation_fn": {"elu": torch.nn.ELU}[settings["activation"]]}
    return _quiet(getattr(sb3, algo.upper())("MlpPolicy", env, policy_kwargs=arch, seed=seed, verbose=0,
                                             device="cpu", **kwargs))


Method = Callable[[str, int, Path, float], tuple[Curve, list[float], int]]
CHECKPOINT = "sb3-checkpoint.safetensors"  # an off-policy SB3 run's checkpoint, in its run's folder
CHECKPOINT_STEPS = 20_000  # env steps between checkpoints (rounded up to whole rollouts)


def sb3_method(algo: str, size: str = "medium") -> Method:
    def run(task: str, seed: int, folder: Path, scale: float) -> tuple[Curve, list[float], int]:
        from stable_baselines3.common.callbacks import BaseCallback

        start = time.perf_counter()
        settings = sb3_settings(algo, task, scale, size)
        model = sb3_model(algo, task, seed, settings)
        test = gym.make(latent_envs.find_task(task).env_id)

        def score(episodes: int, first: int) -> list[float]:
            returns = []
            for j in range(episodes):
                obs, _ = test.reset(seed=first + j)
                total, done = 0.0, False
                while not done:
                    obs, r, terminated, truncated, _ = test.step(model.predict(obs, deterministic=True)[0])
                    total, done = total + float(r), terminated or truncated
                returns.append(total)
            return returns

        steps = settings["total_timesteps"]
        every, curve = max(1, steps // CURVE_POINTS), []

        class Curves(BaseCallback):
            def _on_step(self) -> bool:
                if self.num_timesteps // every > len(curve):
                    first = EVAL_SEED + FINAL_EPISODES + len(curve) * CURVE_EPISODES
                    curve.append((self.num_timesteps, float(np.mean(score(CURVE_EPISODES, first)))))
                return True

        if not resumable(model):
            model.learn(total_timesteps=steps, callback=Curves())
            return curve, score(FINAL_EPISODES, EVAL_SEED), int(model.num_timesteps)
        # learnt in chunks of whole rollouts, each ending in a checkpoint that a later run resumes
        # from, step for step as if it had never stopped; the run's folder locked meanwhile
        checkpoint, key = folder / CHECKPOINT, checkpoint_key(task, seed, settings)
        with run_lock(folder):
            earlier = 0.0
            saved = load_sb3_state(model, checkpoint, key) if checkpoint.exists() else None
            if saved is not None:
                curve, earlier = [tuple(point) for point in saved["curve"]], saved["seconds"]
            rollout = model.train_freq.frequency * model.n_envs
            chunk = -(-CHECKPOINT_STEPS // rollout) * rollout
            while model.num_timesteps < steps:
                model.learn(total_timesteps=min(chunk, steps - model.num_timesteps), callback=Curves(),
                            reset_num_timesteps=False)
                save_sb3_state(model, checkpoint, {**key, "curve": curve,
                                                   "seconds": earlier + time.perf_counter() - start})
            return curve, score(FINAL_EPISODES, EVAL_SEED), int(model.num_timesteps)

    return run


# -- an SB3 off-policy run's checkpoint: safetensors arrays and JSON, never a pickle ------------------------
#: the wrappers' state, with the type each value must have
_WRAPPER_STATE = {"Monitor": {"rewards": lambda v: [float(r) for r in v], "needs_reset": bool, "total_steps": int},
                  "TimeLimit": {"_elapsed_steps": int}}
_MODEL_COUNTS = ("num_timesteps", "_episode_num", "_n_updates")


def resumable(model: object) -> bool:
    """Whether :func:`save_sb3_state` holds all of ``model``'s run: an off-policy algorithm on one
    plain task env that holds no inner env (a point maze's Gymnasium-Robotics env keeps a
    generator of its own), with no action noise or a stateless Gaussian one. (Its learning rate is
    constant, so that each chunk's own progress count changes nothing.)"""
    from stable_baselines3.common.noise import NormalActionNoise
    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

    return (isinstance(model, OffPolicyAlgorithm) and model.n_envs == 1
            and isinstance(model.action_noise, (type(None), NormalActionNoise))
            and not any(isinstance(v, gym.Env) for v in vars(model.env.envs[0].unwrapped).values()))


def checkpoint_key(task: str, seed: int, settings: dict) -> dict:
    """What a checkpoint must match to be resumed: the run's task, seed, settings and SB3 version."""
    import stable_baselines3

    return json.loads(json.dumps({"task": task, "seed": seed, "settings": settings,
                                  "sb3": stable_baselines3.__version__}))


def _env_arrays(env: gym.Env) -> dict[str, np.ndarray]:
    """A plain task env's state as arrays: its own array attributes, its episode memory and every
    array of its MuJoCo data (the integration state, the solver's warm start and the derived
    quantities that its next step reads)."""
    env = env.unwrapped
    arrays = {f"env.{k}": v for k, v in vars(env).items() if isinstance(v, np.ndarray)}
    arrays |= {f"memory.{k}": v for k, v in (getattr(env, "_memory", None) or {}).items()}
    data = getattr(env, "data", None)
    if data is not None:
        arrays |= {f"mujoco.{k}": getattr(data, k) for k in dir(data)
                   if not k.startswith("_") and isinstance(getattr(data, k), np.ndarray)}
        arrays["time.mujoco"] = np.array(data.time)
    return arrays


def _checked(name: str, value: np.ndarray, like: np.ndarray, dtype: bool = True) -> np.ndarray:
    """A copy of ``value`` if it has ``like``'s shape (and dtype), else a ValueError naming both."""
    if value.shape != like.shape or (dtype and value.dtype != like.dtype):
        raise ValueError(f"{name}: {value.dtype}{list(value.shape)} in the checkpoint, {like.dtype}{list(like.shape)} "
                         "in this run")
    return value.copy()


def _set_env_arrays(env: gym.Env, arrays: dict[str, np.ndarray]) -> None:
    """Put back the arrays of :func:`_env_arrays` (under the env's own names only)."""
    for key, current in _env_arrays(env).items():
        kind, _, name = key.partition(".")
        if kind == "env":  # with the dtype it had (Mountain Car's state is float64 after a reset, float32 after a step)
            setattr(env.unwrapped, name, _checked(key, arrays[key], current, dtype=False))
        elif kind == "memory":
            env.unwrapped._memory[name] = _checked(key, arrays[key], current, dtype=False)
        elif kind == "time":
            env.unwrapped.data.time = float(arrays[key])
        elif current.shape == arrays[key].shape:
            current[...] = arrays[key]  # else constraint rows (efc_*) that the last step sized, recomputed by the next


def _wrappers(env: gym.Env) -> list[gym.Wrapper]:
    chain = []
    while isinstance(env, gym.Wrapper):
        chain, env = [*chain, env], env.env
    return [w for w in chain if type(w).__name__ in _WRAPPER_STATE]


def _torch_state(model: object) -> dict[str, torch.Tensor]:
    """The model's networks, optimizers' moments and torch variables (SB3's own save list)."""
    names, variables = model._get_torch_save_params()
    tensors = {}
    for name in names:
        owner, state = attrgetter(name)(model), attrgetter(name)(model).state_dict()
        if isinstance(owner, torch.optim.Optimizer):
            tensors |= {f"{name}/state/{i}/{k}": t for i, moments in state["state"].items() for k, t in moments.items()}
        else:
            tensors |= {f"{name}/{k}": t for k, t in state.items()}
    return tensors | {name: attrgetter(name)(model) for name in variables or ()}


def save_sb3_state(model: object, path: Path, extra: dict) -> None:
    """Everything a :func:`resumable` SB3 run's next step depends on, into one safetensors file:
    its networks and optimizers, its replay buffer's filled rows, its last observation, its env's
    simulator state, wrappers and random generators, the global random generators (NumPy's samples
    the replay buffer, torch's the actions), and ``extra`` (JSON) in the metadata."""
    import random

    from safetensors.numpy import save_file

    env, buffer = model.env.envs[0], model.replay_buffer
    filled = buffer.buffer_size if buffer.full else buffer.pos
    algo_name, keys, pos, has_gauss, cached = np.random.get_state()
    arrays = {**{f"torch.{k}": t.detach().cpu().numpy() for k, t in _torch_state(model).items()},
              **{f"buffer.{k}": v[:filled] for k, v in vars(buffer).items() if isinstance(v, np.ndarray)},
              "model._last_obs": model._last_obs, "model._last_original_obs": model._last_original_obs,
              "model._last_episode_starts": model._last_episode_starts, **_env_arrays(env),
              "rng.torch": torch.get_rng_state().numpy(), "rng.numpy": keys}
    state = {"extra": extra, "counts": {k: int(getattr(model, k)) for k in _MODEL_COUNTS},
             "buffer": {"pos": int(buffer.pos), "full": bool(buffer.full)},
             "wrappers": {type(w).__name__: {k: getattr(w, k) for k in _WRAPPER_STATE[type(w).__name__]}
                          for w in _wrappers(env)},
             "numpy": [algo_name, pos, has_gauss, cached], "python": random.getstate(),
             "env_rng": env.unwrapped.np_random.bit_generator.state,
             "action_rng": model.action_space.np_random.bit_generator.state}
    atomic_write(path, lambda tmp: save_file({k: np.require(v, requirements="C") for k, v in arrays.items()}, tmp,
                                             metadata={"state": json.dumps(state)}))


def _saved_state(path: Path) -> dict:
    from safetensors import safe_open

    with safe_open(str(path), "np") as file:
        return json.loads(file.metadata()["state"])


def checkpoint_seconds(path: Path, key: dict) -> float:
    """The seconds the run of ``key`` had spent when it saved the checkpoint ``path`` (0 without
    one, or where it is another run's)."""
    from safetensors import SafetensorError

    try:
        extra = _saved_state(path)["extra"]
    except (OSError, SafetensorError, ValueError, KeyError, TypeError):  # none, or not one this run resumes from
        return 0.0
    return float(extra["seconds"]) if {k: extra.get(k) for k in key} == key else 0.0


def load_sb3_state(model: object, path: Path, key: dict) -> dict | None:
    """Put the run that :func:`save_sb3_state` saved into ``model`` (built with the same settings)
    and return its ``extra``; None (and ``model`` untouched) where ``key`` (:func:`checkpoint_key`)
    is not the checkpoint's: that run starts afresh. A ValueError names a damaged checkpoint."""
    from safetensors import SafetensorError
    from safetensors.numpy import load_file

    try:
        state = _saved_state(path)
        if key != {k: state["extra"].get(k) for k in key}:
            print(f"{path}: the checkpoint of another run or settings; the run starts afresh", flush=True)
            return None
        _restore(model, load_file(str(path)), state)
    except (OSError, SafetensorError, ValueError, KeyError, TypeError, RuntimeError) as error:
        raise ValueError(f"{path}: a damaged checkpoint ({type(error).__name__}: {error}); remove it to start the "
                         "run afresh") from None
    return state["extra"]


def _restore(model: object, arrays: dict[str, np.ndarray], state: dict) -> None:
    import random

    model.env.reset()  # the wrappers' first reset; the state below then replaces the env's
    names, variables = model._get_torch_save_params()
    tensors = {k.removeprefix("torch."): torch.from_numpy(v) for k, v in arrays.items() if k.startswith("torch.")}
    for name in names:
        owner = attrgetter(name)(model)
        mine = {k.removeprefix(f"{name}/"): t for k, t in tensors.items() if k.startswith(f"{name}/")}
        if isinstance(owner, torch.optim.Optimizer):
            moments: dict[int, dict] = {}
            for k, t in mine.items():
                _, i, moment = k.split("/")
                moments.setdefault(int(i), {})[moment] = t
            owner.load_state_dict({**owner.state_dict(), "state": moments})
        else:
            owner.load_state_dict(mine)
    with torch.no_grad():
        for name in variables or ():
            attrgetter(name)(model).copy_(tensors[name])
    buffer = model.replay_buffer
    buffer.pos, buffer.full = int(state["buffer"]["pos"]), bool(state["buffer"]["full"])
    if not 0 <= buffer.pos < buffer.buffer_size:
        raise ValueError(f"a replay buffer position {buffer.pos} outside [0, {buffer.buffer_size})")
    filled = buffer.buffer_size if buffer.full else buffer.pos
    for name, current in vars(buffer).items():
        if isinstance(current, np.ndarray):
            current[:filled] = _checked(f"buffer.{name}", arrays[f"buffer.{name}"], current[:filled])
    obs = (model.n_envs, *model.observation_space.shape)
    for name, like in (("_last_obs", obs), ("_last_original_obs", obs), ("_last_episode_starts", (model.n_envs,))):
        value = arrays[f"model.{name}"]
        setattr(model, name, _checked(f"model.{name}", value, np.empty(like, value.dtype)))
    for name in _MODEL_COUNTS:
        setattr(model, name, int(state["counts"][name]))
    env = model.env.envs[0]
    _set_env_arrays(env, arrays)
    for wrapper in _wrappers(env):
        kind = type(wrapper).__name__
        for name, cast in _WRAPPER_STATE[kind].items():
            setattr(wrapper, name, cast(state["wrappers"][kind][name]))
    env.unwrapped.np_random.bit_generator.state = state["env_rng"]
    model.action_space.np_random.bit_generator.state = state["action_rng"]
    torch.set_rng_state(torch.from_numpy(arrays["rng.torch"]))
    algo_name, pos, has_gauss, cached = state["numpy"]
    np.random.set_state((algo_name, arrays["rng.numpy"], int(pos), int(has_gauss), float(cached)))
    version, internal, gauss = state["python"]
    random.setstate((int(version), tuple(int(x) for x in internal), gauss if gauss is None else float(gauss)))


SB3 = ("ppo", "sac", "td3", "ddpg")


def method(name: str) -> Method:
    """The run function of a method name (see the module docstring)."""
    base, _, variant = name.partition("@")
    if base == "latent-pgpe" and variant:
        return lambda task, seed, folder, scale: latent_search(task, seed, folder, scale, variant)
    if base in SB3:
        return sb3_method(base, variant or "medium")
    runs: dict[str, Method] = {"latent-pgpe": latent_search, "parameter-pgpe": parameter_pgpe,
                               "latent-default": lambda *a: latent_search(*a, settings="default")}
    if name in runs:
        return runs[name]
    raise ValueError(f"unknown method {name!r}; known: {', '.join(METHODS)}, latent-pgpe@<decoder>, "
                     f"<{'|'.join(SB3)}>@<policy size>")


def method_settings(task: str, name: str, scale: float) -> dict:
    """The settings method ``name`` runs with on ``task`` (the search's, or SB3's hyper-parameters):
    recorded with each run, and a finished run whose settings differ (the package's defaults or
    the budget changed since) runs again."""
    spec = latent_envs.find_task(task)
    base, _, variant = name.partition("@")
    if base in SB3:
        return sb3_settings(base, task, scale, variant or "medium")
    if name == "parameter-pgpe":
        return {**PAPER_SETTINGS[spec.family], "generations": generations(task, scale)}
    settings = search_settings(spec, "default" if name == "latent-default" else "paper")
    return dataclasses.asdict(settings.replace(generations=max(1, round(settings.generations * scale))))


def run_one(task: str, name: str, seed: int, path: str, scale: float) -> str:
    """One run into the JSON file ``path`` (a Ray task)."""
    torch.set_num_threads(1)
    start, folder = time.perf_counter(), Path(path).with_suffix("")
    earlier = (checkpoint_seconds(folder / CHECKPOINT, checkpoint_key(task, seed, method_settings(task, name, scale)))
               if name.partition("@")[0] in SB3 else 0.0)
    curve, final, used = method(name)(task, seed, folder, scale)
    record = {"task": task, "method": name, "seed": seed, "scale": scale, "curve": curve, "final_returns": final,
              "env_steps": used, "seconds": earlier + time.perf_counter() - start,
              "settings": method_settings(task, name, scale)}
    atomic_write(Path(path), lambda tmp: Path(tmp).write_text(json.dumps(record)))
    if (folder / CHECKPOINT).exists():
        (folder / CHECKPOINT).unlink()
        (folder / LOCK_NAME).unlink(missing_ok=True)
        if not any(folder.iterdir()):
            folder.rmdir()
    return path


def _check(task: str, name: str) -> None:
    """A ValueError before anything runs if ``name`` is not a method or cannot run on ``task``."""
    method(name)
    method_settings(task, name, 1.0)  # an unknown policy size
    if name.startswith("latent-pgpe@"):
        decoder = latent_envs.load_decoder(name.partition("@")[2])
        if decoder.family.family != latent_envs.find_task(task).family:
            raise ValueError(f"{name}: a decoder of {decoder.family.family}, not of {task}'s family")


def run(tasks: list[str], names: list[str], seeds: list[int], out: Path, scale: float, address: str | None,
        num_cpus: int | None) -> None:
    for t in tasks:
        for name in names:
            _check(t, name)
    todo = [(t, m, s, out / t / f"{m}-seed{s}.json") for t in tasks for m in names for s in seeds]
    stale = [job for job in todo if job[3].exists()
             and changed_settings(json.loads(job[3].read_text()).get("settings", {}), method_settings(*job[:2], scale))]
    todo = [job for job in todo if not job[3].exists()] + stale
    print(f"{len(todo)} runs to do in {out}/" + (f" ({len(stale)} of them finished with other settings)"
                                                 if stale else ""))
    if not todo:
        return
    ray = connect(address, num_cpus)
    task = ray.remote(num_cpus=1)(run_one)
    refs = [task.remote(t, m, s, str(p), scale) for t, m, s, p in todo]
    jobs = dict(zip(refs, todo, strict=True))
    failed = 0
    while refs:
        (done,), refs = ray.wait(refs)
        try:
            print(f"finished {ray.get(done)}", flush=True)
        except Exception as error:  # the run's own, or a lost worker's: the others go on
            failed += 1
            print(f"failed {jobs[done][3]}: {type(error).__name__}: {error}", flush=True)
    if failed:
        raise SystemExit(f"{failed} of {len(jobs)} runs failed (above); the others are in {out}/")


# -- the report --------------------------------------------------------------------------------------
def _load(out: Path, task: str, methods: list[str], seeds: list[int] | None = None) -> dict[str, list[dict]]:
    """The finished records of ``methods`` on ``task`` in ``out``, by method (of ``seeds`` only, if given)."""
    runs: dict[str, list[dict]] = {name: [] for name in methods}
    for path in sorted((out / task).glob("*.json")):
        record = json.loads(path.read_text())
        if record["method"] in runs and (seeds is None or record["seed"] in seeds):
            runs[record["method"]].append(record)
    return {name: records for name, records in runs.items() if records}


def near_best(finals: dict[str, list[float]]) -> float:
    """90% of the best mean final return of any method (within 10% of it where it is negative)."""
    best = max(float(np.mean(values)) for values in finals.values())
    return best - 0.1 * abs(best)


def steps_to(records: list[dict], target: float) -> np.ndarray:
    """Per run, the env steps of its curve's first point at or above ``target`` (inf: never)."""
    return np.array([next((x for x, y in r["curve"] if y >= target), np.inf) for r in records], dtype=float)


def _median_steps(steps: np.ndarray) -> str:
    median = np.median(steps)
    reached = f"({np.isfinite(steps).sum()}/{len(steps)})"
    return f"{median:,.0f} {reached}" if np.isfinite(median) else f"never {reached}"


def report(out: Path, folder: Path, tasks: list[str], methods: list[str], seeds: list[int] | None = None) -> None:
    """One learning-curve PNG per task and a markdown table of the finished runs of ``methods``
    (in that order; of ``seeds`` only, if given: ``--seeds``), into ``folder``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from rliable import library as rly

    for task in tasks:
        latent_envs.find_task(task)  # a ValueError naming an unknown task
    if not any(_load(out, task, methods, seeds) for task in tasks):
        raise SystemExit(f"no finished runs of {', '.join(methods)} in {out}/: nothing to report")
    folder.mkdir(parents=True, exist_ok=True)
    rows = ["| task | method | seeds | final return | env steps | success | runs reaching the threshold: their median "
            "steps | steps to 90% of the best: median (runs reaching it) |", "|---|---|---:|---:|---:|---:|---:|---:|"]
    ran = [name for name in methods if any(name in _load(out, task, methods, seeds) for task in tasks)]
    fastest = ["| task | 90% of the best final return | " + " | ".join(ran) + " | fastest |",
               "|---|---:|" + "---:|" * len(ran) + "---|"]
    for task in tasks:
        runs = _load(out, task, methods, seeds)
        if not runs:
            continue
        target = near_best({name: [np.mean(r["final_returns"]) for r in records] for name, records in runs.items()})
        to_target = {name: steps_to(records, target) for name, records in runs.items()}
        for name, records in runs.items():
            if len({r["scale"] for r in records}) > 1:
                raise SystemExit(f"{out}/{task}: the runs of {name} have different budgets (--scale "
                                 f"{sorted({r['scale'] for r in records})}); report one budget at a time")
        threshold = gym.spec(latent_envs.find_task(task).env_id).reward_threshold
        every = [r for rs in runs.values() for r in rs]
        grid = np.unique([0, *(x for r in every for x, _ in r["curve"]), *(r["env_steps"] for r in every)])
        fig, ax = plt.subplots(figsize=(6, 4))
        for name, records in runs.items():
            # from every run's first point (a warm start's steps come before it) on, and beyond its
            # last one its final evaluation (100 episodes)
            started = (grid >= max(r["curve"][0][0] for r in records)) & (grid > 0)
            curves = np.array([np.interp(grid[started], *np.array(r["curve"]).T, right=np.mean(r["final_returns"]))
                               for r in records])
            np.random.seed(0)  # rliable resamples with NumPy's global generator: the same figure every time
            point, interval = rly.get_interval_estimates({name: curves}, lambda x: np.mean(x, axis=0), reps=2000)
            ax.plot(grid[started], point[name], label=f"{name} ({len(records)})")
            ax.fill_between(grid[started], interval[name][0], interval[name][1], alpha=0.2)
            finals = np.array([np.mean(r["final_returns"]) for r in records])
            success, steps = "-", "-"
            if threshold is not None:
                success = f"{np.mean(finals >= threshold):.0%}"
                reached = [next((x for x, y in r["curve"] if y >= threshold), None) for r in records]
                reached = [x for x in reached if x is not None]
                steps = f"{len(reached)}/{len(records)}: {np.median(reached):,.0f}" if reached else f"0/{len(records)}"
            used = np.mean([r["env_steps"] for r in records])
            rows.append(f"| `{task}` | {name} | {len(records)} | {finals.mean():.2f} ± {finals.std():.2f} | "
                        f"{used:,.0f} | {success} | {steps} | {_median_steps(to_target[name])} |")
        medians = {name: float(np.median(steps)) for name, steps in to_target.items()}
        least = min(medians.values())
        winners = ", ".join(name for name, m in medians.items() if m == least) if np.isfinite(least) else "-"
        fastest.append(f"| `{task}` | {target:.2f} | " + " | ".join(
            _median_steps(to_target[name]) if name in to_target else "not run" for name in ran)
            + f" | {winners} |")
        if threshold is not None:
            ax.axhline(threshold, color="k", ls="--", lw=1)
        ax.set_xscale("log")  # the methods part in the first tens of thousands of steps
        ax.set_xlabel("environment steps (log scale)")
        ax.set_ylabel("return (10 episodes)")
        ax.set_title(f"{task}: mean and 95% CI over seeds", fontsize=9)
        ax.legend(fontsize=7)
        fig.savefig(folder / f"{task.removesuffix('-v0')}.png", dpi=100, bbox_inches="tight")
        plt.close(fig)
    text = "\n".join(rows) + "\n\nEnv steps to 90% of the best final return of any method (the best method's mean " \
        "over seeds; within 10% of it where it is negative): the first curve point at or above it, median over " \
        "seeds, a run that never gets there counted as never (runs reaching it in brackets).\n\n" + \
        "\n".join(fastest) + "\n"
    atomic_write(folder / "table.md", lambda tmp: Path(tmp).write_text(text))
    print(text)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=["paper"], help="task ids, or 'paper' (the paper's 8, the "
                        "default), 'locomotion' (the 8 Hopper and HalfCheetah tasks) and 'zoo' (the tasks of "
                        f"{', '.join(ZOO_FAMILIES)})")
    parser.add_argument("--methods", nargs="+", default=list(METHODS), help="methods (see the docstring)")
    parser.add_argument("--seeds", nargs="+", default=["0-9"], help="seeds and ranges (default 0-9)")
    parser.add_argument("--out", default=KEPT, help="one JSON per run, and a latent search's output folder "
                        "beside it (both kept in the repository: the report reads the records, the zoo's GIFs "
                        "replay the folders' solutions)")
    parser.add_argument("--scale", type=float, default=1.0, help="budget factor (1: the paper's; small for a check)")
    parser.add_argument("--address", help="an existing Ray cluster (default: a local Ray)")
    parser.add_argument("--num-cpus", type=int, help="CPUs of the local Ray (default all)")
    parser.add_argument("--report", help="write the figures and table of the finished runs of --methods into this "
                        "folder")
    args = parser.parse_args()
    out = Path(args.out)
    tasks = [task for name in args.tasks for task in TASK_GROUPS.get(name, [name])]
    if args.scale != 1 and not args.report and out == Path(KEPT):
        parser.error(f"--scale {args.scale} needs its own --out: {KEPT} keeps the records at the paper's budgets")
    if args.report:
        report(out, Path(args.report), tasks, args.methods, parse_seeds(args.seeds))
    else:
        run(tasks, args.methods, parse_seeds(args.seeds), out, args.scale, args.address, args.num_cpus)


if __name__ == "__main__":
    main()
