"""MuJoCo task envs and their batched simulator on ``mujoco.batch.Batch``.

A family subclasses Gymnasium's own env (``HopperEnv``, ...) for its model, reset and
rendering, and :class:`MujocoTaskEnv` for the behavioural step. It writes its observation and
features once, as static functions of batched ``qpos``/``qvel`` (and any derived MjData fields
it names in ``derived_fields``); the env calls them with a batch of one, :class:`MujocoSimulator`
with the running episodes of a ``Batch``. ``Batch`` steps are bit-identical to ``mj_step`` on
one ``MjData``, so the two paths agree exactly.
"""

from __future__ import annotations

from typing import Any, ClassVar, Mapping

import mujoco
import mujoco.batch
import numpy as np
from gymnasium import spaces, utils

from ..catalogue import load_family
from ..rewards import Features
from .base import Simulator, Task, info_from

State = Mapping[str, np.ndarray]  # "qpos" (n, nq), "qvel" (n, nv) and the family's derived fields
Memory = dict[str, np.ndarray]  # per-episode quantities a family carries between steps


class MujocoTaskEnv:
    """Mixin that turns a Gymnasium MuJoCo env into a behavioural task env.

    Subclasses set ``family`` and implement :meth:`observe`, :meth:`measure`, and optionally
    :meth:`start_memory`, :meth:`feature_params` and ``derived_fields``.
    """

    family: ClassVar[str]
    derived_fields: ClassVar[tuple[str, ...]] = ()

    def __init__(self, task: str, **kwargs: Any):
        self.task = Task.from_id(task, self.family)
        super().__init__(**kwargs)  # the Gymnasium env
        utils.EzPickle.__init__(self, task, **kwargs)
        dim = load_family(self.family).observation_dim
        self.observation_space = spaces.Box(-np.inf, np.inf, (dim,), dtype=np.float64)
        self._params = self.feature_params(self.model, self.dt)
        self._memory: Memory = {}

    # -- the family's batched definition -----------------------------------------------------
    @staticmethod
    def observe(qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    @staticmethod
    def measure(before: State, after: State, memory: Memory, params: Mapping[str, Any]) -> tuple[Features, Memory]:
        raise NotImplementedError

    @staticmethod
    def start_memory(qpos: np.ndarray, qvel: np.ndarray) -> Memory:
        return {}

    @classmethod
    def feature_params(cls, model: mujoco.MjModel, dt: float) -> dict[str, Any]:
        return {"dt": dt, **load_family(cls.family).parameters}

    # -- Gymnasium env, batch of one ---------------------------------------------------------
    def _state(self) -> dict[str, np.ndarray]:
        fields = ("qpos", "qvel", *self.derived_fields)
        return {name: getattr(self.data, name)[None].copy() for name in fields}

    def _get_obs(self) -> np.ndarray:
        return self.observe(self.data.qpos[None], self.data.qvel[None])[0]

    def reset_model(self) -> np.ndarray:
        obs = super().reset_model()
        self._memory = self.start_memory(self.data.qpos[None], self.data.qvel[None])
        return obs

    def step(self, action: np.ndarray):
        before = self._state()
        self.do_simulation(action, self.frame_skip)
        features, self._memory = self.measure(before, self._state(), self._memory, self._params)
        reward, terminated = self.task.score(features)
        if self.render_mode == "human":
            self.render()
        return self._get_obs(), float(reward[0]), bool(terminated[0]), False, info_from(features)


class MujocoSimulator(Simulator):
    """Episodes of a :class:`MujocoTaskEnv` family on one ``mujoco.batch.Batch``.

    Initial states come from a reference env's own ``reset(seed=...)``, so episode ``i``
    starts exactly where ``env.reset(seed=seeds[i])`` does.
    """

    def __init__(self, env_cls: type[MujocoTaskEnv], capacity: int, threads: int = 0):
        self.env_cls = env_cls
        self.family = env_cls.family
        first_task = next(iter(load_family(env_cls.family).tasks))
        self._env = env_cls(first_task)
        self._params = env_cls.feature_params(self._env.model, self._env.dt)
        self._batch = mujoco.batch.Batch(self._env.model, capacity, nthread=threads)
        self._fields = {name: self._batch.bind(name) for name in ("qpos", "qvel", "ctrl", *env_cls.derived_fields)}
        self.capacity = capacity
        self._active = np.arange(0)
        self._memory: Memory = {}

    def reset(self, seeds: np.ndarray) -> None:
        n = len(seeds)
        if n > self.capacity:
            raise ValueError(f"{n} episodes exceed the simulator's capacity {self.capacity}")
        self._active = np.arange(n)
        self._batch.reset(ids=self._active, stage=mujoco.mjtStage.mjSTAGE_NONE)
        qpos, qvel = self._fields["qpos"], self._fields["qvel"]
        data = self._env.unwrapped.data
        for i, seed in enumerate(seeds):
            self._env.reset(seed=int(seed))
            qpos[i], qvel[i] = data.qpos, data.qvel
        self._memory = self.env_cls.start_memory(qpos[:n], qvel[:n])

    def _state(self) -> dict[str, np.ndarray]:
        a = self._active
        return {name: self._fields[name][a] for name in ("qpos", "qvel", *self.env_cls.derived_fields)}

    def observe(self) -> np.ndarray:
        a = self._active
        return self.env_cls.observe(self._fields["qpos"][a], self._fields["qvel"][a])

    def step(self, actions: np.ndarray) -> Features:
        a = self._active
        before = {"qpos": self._fields["qpos"][a]}
        self._fields["ctrl"][a] = actions
        self._batch.step(ids=a, nstep=self._env.frame_skip)
        features, self._memory = self.env_cls.measure(before, self._state(), self._memory, self._params)
        return features

    def keep(self, mask: np.ndarray) -> None:
        self._active = self._active[mask]
        self._memory = {k: v[mask] for k, v in self._memory.items()}
