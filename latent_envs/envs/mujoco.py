"""MuJoCo task envs and their batched simulator on ``mujoco.batch.Batch``.

A family subclasses Gymnasium's own env (``HopperEnv``, ...) for its model, reset and
rendering, and :class:`MujocoTaskEnv` for the behavioural step. It writes its observation and
features once, as static functions of a :data:`State` -- ``qpos``, ``qvel`` and any derived
MjData fields it names in ``derived_fields`` -- with any leading batch shape: they index the last
axes (``qpos[..., 0]``) and reduce over ``axis=-1``. :class:`MujocoSimulator` calls them with the
``(n, ...)`` fields of the running episodes of a ``Batch``; the env with its own ``MjData``
fields, unbatched, so that its features are numpy scalars and a step pays scalar operations, not
array calls. ``Batch`` steps are bit-identical to ``mj_step`` on one ``MjData``, and its derived
fields lag one substep behind the state as ``MjData``'s do after ``mj_step``, so the two paths
agree exactly. A step's ``before`` holds the ``before_fields`` of the ``after`` state of the step
before it (at reset: the state ``mj_forward`` computes there), and ``after`` also holds the step's
``action``.

Besides a family's own features, every step measures the ``action`` and each hinge and slide
joint of the model by its name: ``<joint>_pos`` and ``<joint>_vel`` (:func:`joint_features`), so
that a task of one's own can read any joint or charge for control.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator, Mapping
from typing import Any, ClassVar

import mujoco
import mujoco.batch
import numpy as np
from gymnasium import logger, spaces, utils
from gymnasium.envs.mujoco.mujoco_env import MujocoEnv

from .base import Simulator, Slots, Task, TaskEnv
from .catalogue import load_family
from .rewards import Features
from .wrappers import unit_action_map

#: "qpos" ([n,] nq), "qvel" ([n,] nv), the family's derived fields and, after a step, its "action" ([n,] nu)
State = Mapping[str, np.ndarray]
Memory = dict[str, np.ndarray]  # per-episode quantities a family carries between steps


#: the Gymnasium keywords a task env honours: rendering only, so that the env stays the engine's twin
RENDER_KWARGS = frozenset({"render_mode", "width", "height", "camera_id", "camera_name", "default_camera_config",
                           "max_geom", "visual_options"})
#: MuJoCo compiler warnings about Gymnasium's own model files, not the user's to act on
_ASSET_WARNINGS = ("compiler attribute 'settotalmass' is deprecated",)


def check_render_kwargs(env_cls: type, kwargs: Mapping[str, Any]) -> None:
    """A TypeError naming the keywords of ``kwargs`` that are not :data:`RENDER_KWARGS`."""
    other = sorted(set(kwargs) - RENDER_KWARGS)
    if other:
        raise TypeError(
            f"{env_cls.__name__} takes task and the rendering keywords {sorted(RENDER_KWARGS)}, not {other}: "
            f"the task fixes the model, reward, termination and observation (the engine simulates the same)")


@contextlib.contextmanager
def compiler_warnings() -> Iterator[None]:
    """While a Gymnasium model compiles: drop :data:`_ASSET_WARNINGS` and pass other MuJoCo
    warnings to ``gymnasium.logger`` (MuJoCo's default handler prints them and appends them to
    ``MUJOCO_LOG.TXT`` in the current folder)."""
    previous = mujoco.get_mju_user_warning()

    def warn(message: str) -> None:
        if not message.startswith(_ASSET_WARNINGS):
            logger.warn(f"MuJoCo: {message}")

    mujoco.set_mju_user_warning(warn)
    try:
        yield
    finally:
        mujoco.set_mju_user_warning(previous)


Joints = tuple[tuple[str, int, str, int], ...]  # (position feature, qpos address, velocity feature, dof address)


def named_joints(model: mujoco.MjModel) -> Joints:
    """The feature names and addresses of every hinge and slide joint of ``model``."""
    kinds = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
    joints = []
    for j in range(model.njnt):
        if model.jnt_type[j] in kinds:
            name = model.joint(j).name or f"joint{j}"
            joints.append((f"{name}_pos", int(model.jnt_qposadr[j]), f"{name}_vel", int(model.jnt_dofadr[j])))
    return tuple(joints)


def joint_features(qpos: np.ndarray, qvel: np.ndarray, joints: Joints) -> Features:
    """``<joint>_pos`` and ``<joint>_vel`` of ``joints``: ``(n,)`` copies for a batch, numpy
    scalars for one state."""
    pos, vel = (list(x) if x.ndim == 1 else x.T.copy() for x in (qpos, qvel))
    features = {}
    for pos_name, i, vel_name, j in joints:
        features[pos_name] = pos[i]
        features[vel_name] = vel[j]
    return features


class MujocoDefinition:
    """A MuJoCo family's batched definition, what :class:`MujocoSimulator` calls: ``family``,
    :meth:`observe`, :meth:`measure`, and optionally :meth:`start_memory`, :meth:`feature_params`,
    ``derived_fields``, ``before_fields`` and :meth:`control`; both paths read a step's features from
    :meth:`features`. Its env class (``ENV``) also gives the simulator its
    ``model``, ``data``, ``dt``, ``frame_skip`` and ``reset(seed=...)``: :class:`MujocoTaskEnv`
    through a Gymnasium ``MujocoEnv``, or the family's own properties."""

    family: ClassVar[str]
    derived_fields: ClassVar[tuple[str, ...]] = ()
    #: the state fields :meth:`measure` reads of ``before``: only those are kept across a step
    before_fields: ClassVar[tuple[str, ...]] = ("qpos",)

    @staticmethod
    def observe(state: State) -> np.ndarray:
        """The observations of ``state`` (``qpos``, ``qvel`` and the ``derived_fields``, each of
        any leading batch shape): ``(..., S)``, as the Gymnasium env's ``_get_obs`` gives them."""
        raise NotImplementedError

    @staticmethod
    def measure(before: State, after: State, memory: Memory, params: Mapping[str, Any]) -> tuple[Features, Memory]:
        """The family's features of one step, from ``before`` (its ``before_fields``) to ``after``
        (the whole state and ``action``, the env's action), and the memory after it; ``params`` is
        :meth:`feature_params`'s. Arrays over the batch, numpy scalars for one state."""
        raise NotImplementedError

    @staticmethod
    def start_memory(state: State) -> Memory:
        """What the features carry across steps (arrays over the batch), at an episode's start."""
        return {}

    @classmethod
    def feature_params(cls, model: mujoco.MjModel, dt: float) -> dict[str, Any]:
        """The constants :meth:`measure` reads: ``dt``, the named ``joints`` and the catalogue's
        ``parameters`` of the family; a family adds what its model gives (body ids)."""
        return {"dt": dt, "joints": named_joints(model), **load_family(cls.family).parameters}

    @classmethod
    def features(cls, before: State, after: State, memory: Memory,
                 params: Mapping[str, Any]) -> tuple[Features, Memory]:
        """A step's features: its action, the joints' (:func:`joint_features`) and the family's
        (:meth:`measure`)."""
        features, memory = cls.measure(before, after, memory, params)
        joints = joint_features(after["qpos"], after["qvel"], params["joints"])
        return {**joints, **features, "action": after["action"]}, memory

    #: ``control(qvel, actions) -> (qvel, ctrl)``, applied before each physics step, for a family
    #: whose env clips the state or the action first; None: ``ctrl = actions``
    control: ClassVar[Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]] | None] = None


class MujocoTaskEnv(TaskEnv, MujocoDefinition):
    """Mixin that turns a Gymnasium MuJoCo env into a behavioural task env.

    Subclasses set ``family`` and implement :meth:`observe`, :meth:`measure`, and optionally
    :meth:`start_memory`, :meth:`feature_params`, ``derived_fields``, ``before_fields`` and
    ``env_kwargs``.
    """

    #: keywords of the Gymnasium env's constructor that the family fixes (Ant: no contact forces)
    env_kwargs: ClassVar[Mapping[str, Any]] = {}

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        mro = cls.__mro__
        if MujocoEnv not in mro or mro.index(MujocoTaskEnv) > mro.index(MujocoEnv):
            raise TypeError(f"{cls.__name__} must subclass MujocoTaskEnv before a Gymnasium MuJoCo env, e.g. "
                            f"class {cls.__name__}(MujocoTaskEnv, HopperEnv): its step, reset and observation win")

    def __init__(self, task: str, **kwargs: Any):
        self.task = Task.from_id(task, self.family)
        check_render_kwargs(type(self), kwargs)
        with compiler_warnings():
            super().__init__(**self.env_kwargs, **kwargs)  # the Gymnasium env
        utils.EzPickle.__init__(self, task, **kwargs)
        dim = load_family(self.family).observation_dim
        self.observation_space = spaces.Box(-np.inf, np.inf, (dim,), dtype=np.float64)
        self._params = self.feature_params(self.model, self.dt)
        self._names = ("qpos", "qvel", *self.derived_fields)
        self._memory: Memory | None = None  # set by reset

    # -- Gymnasium env: one state, without a batch axis ---------------------------------------
    def _state(self) -> dict[str, np.ndarray]:
        return {name: getattr(self.data, name) for name in self._names}

    def _get_obs(self) -> np.ndarray:
        return self.observe(self._state())

    def reset_model(self) -> np.ndarray:
        obs = super().reset_model()
        self._memory = self.start_memory(self._state())
        return obs

    @property
    def started(self) -> bool:
        return self._memory is not None

    def advance(self, action: np.ndarray) -> tuple[np.ndarray, Features]:
        before = {name: getattr(self.data, name).copy() for name in self.before_fields}
        self.do_simulation(action, self.frame_skip)
        after = {**self._state(), "action": np.array(action)}  # a copy: the caller may reuse its array
        features, self._memory = self.features(before, after, self._memory, self._params)
        if self.render_mode == "human":
            self.render()
        return self._get_obs(), features


class MujocoSimulator(Simulator):
    """Episode slots of a :class:`MujocoTaskEnv` family on one ``mujoco.batch.Batch``.

    Initial states come from a reference env's own ``reset(seed=...)``, so an episode starts
    exactly where ``env.reset(seed=...)`` does (a family with derived fields gets them computed
    there by ``mj_forward``, as Gymnasium's ``set_state`` does). Actions in ``[-1, 1]`` are mapped
    onto the env's action box as ``RescaleAction`` maps them (:meth:`FamilySpec.wrap_env`), where the
    box is another. The policy forward between steps runs on one
    torch thread: torch's spinning OpenMP workers and MuJoCo's threads slow each other down
    several-fold when both take every core.
    """

    torch_threads = 1

    def __init__(self, env_cls: type[MujocoDefinition], capacity: int, threads: int = 0):
        self.env_cls = env_cls
        self.family = env_cls.family
        self.capacity = capacity
        self._env = env_cls(next(iter(load_family(env_cls.family).tasks)))
        self._params = self._env._params
        self._to_env = unit_action_map(self._env.action_space)  # policies act in [-1, 1]
        self._batch = mujoco.batch.Batch(self._env.model, capacity, nthread=threads)
        self._names = ("qpos", "qvel", *env_cls.derived_fields)
        self._fields = {name: self._batch.bind(name) for name in (*self._names, "ctrl")}
        self._memory: Memory = {}

    def start(self, slots: Slots, seeds: np.ndarray) -> None:
        slots = np.arange(self.capacity)[slots]
        self._batch.reset(ids=slots, stage=mujoco.mjtStage.mjSTAGE_NONE)
        qpos, qvel, data = self._fields["qpos"], self._fields["qvel"], self._env.data
        for slot, seed in zip(slots, seeds, strict=True):
            self._env.reset(seed=int(seed))
            qpos[slot], qvel[slot] = data.qpos, data.qvel
        if self.env_cls.derived_fields:
            self._batch.forward(ids=slots)
        fresh = self.env_cls.start_memory(self._state(slots))
        for name, value in fresh.items():
            if name not in self._memory:
                self._memory[name] = np.zeros((self.capacity, *value.shape[1:]), dtype=value.dtype)
            self._memory[name][slots] = value

    def _state(self, slots: Slots, names: tuple[str, ...] | None = None) -> dict[str, np.ndarray]:
        """The fields ``names`` (default: the whole state) of ``slots``: copies, but for a slice."""
        return {name: self._fields[name][slots] for name in (self._names if names is None else names)}

    def observe(self, slots: Slots) -> np.ndarray:
        return self.env_cls.observe(self._state(slots))

    def step(self, slots: Slots, actions: np.ndarray) -> Features:
        if self._to_env is not None:
            actions = self._to_env(actions)
        before = self._state(slots, self.env_cls.before_fields)
        if isinstance(slots, slice):
            before = {name: value.copy() for name, value in before.items()}
        ctrl = actions
        if self.env_cls.control is not None:
            qvel, ctrl = self.env_cls.control(self._fields["qvel"][slots], actions)
            self._fields["qvel"][slots] = qvel
        self._fields["ctrl"][slots] = ctrl
        self._batch.step(ids=None if isinstance(slots, slice) else slots, nstep=self._env.frame_skip)
        after = {**self._state(slots), "action": actions}
        memory = {name: value[slots] for name, value in self._memory.items()}
        features, memory = self.env_cls.features(before, after, memory, self._params)
        for name, value in memory.items():
            self._memory[name][slots] = value
        return features
