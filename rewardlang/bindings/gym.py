"""gymnasium bindings: `env gym("HalfCheetah-v5")`.

Sources (all read right after each `env.step`):

    info.x_velocity        a key of the info dict that step returns (checked by a probe step)
    data.qpos[0]           any array field of the MuJoCo `MjData` (qpos, qvel, ctrl, cfrc_ext,
    data.cfrc_ext          xpos, ...); fields with two axes are flattened in C order
    action                 the action given to step
    obs, next_obs          the observations before and after the step (flat)
"""

from __future__ import annotations

import gymnasium
import numpy as np

from rewardlang import ast
from rewardlang.bindings.base import Binding, BoundEnv, Step
from rewardlang.bindings.quiet import without_settotalmass_warning
from rewardlang.bindings.sources import E_UNKNOWN_ENV, E_UNKNOWN_SOURCE, Getter, choices_hint, dotted, fail

_BUILTINS = ("action", "obs", "next_obs", "info", "data")


def check_ref(args: tuple[str, ...], span: ast.Span) -> None:
    if len(args) != 1:
        raise fail(E_UNKNOWN_ENV, "gym(...) takes one environment id", span, 'e.g. env gym("HalfCheetah-v5")')
    if args[0] not in gymnasium.envs.registry:
        raise fail(E_UNKNOWN_ENV, f"unknown gymnasium environment '{args[0]}'", span,
                   choices_hint(args[0], gymnasium.envs.registry, "environments"))


def action_bounds(space) -> tuple[np.ndarray, np.ndarray]:
    """Box bounds, or 0 .. n-1 for a Discrete space."""
    if isinstance(space, gymnasium.spaces.Discrete):
        return np.float64(space.start), np.float64(space.start + space.n - 1)
    return np.asarray(space.low, dtype=np.float64), np.asarray(space.high, dtype=np.float64)


def flat(obs) -> np.ndarray:
    return np.asarray(obs, dtype=np.float64).ravel()


class GymEnv(BoundEnv):
    """One gymnasium env; `env` wraps an existing instance (the user-facing wrapper does that)."""

    def __init__(self, env_id: str, seed: int | None, env=None, info: dict | None = None) -> None:
        super().__init__()
        if env is None:
            with without_settotalmass_warning():
                env = gymnasium.make(env_id)
        self.raw = env
        self._seed = seed
        self._info: dict = dict(info or {})  # a template until the first step, so keys resolve
        self._obs = self._next_obs = np.zeros(self.raw.observation_space.shape)
        self._action = np.zeros(self.raw.action_space.shape)

    def probe(self) -> "GymEnv":
        """Reset and take one step (mid-range, or action 0), so that info keys and data are real."""
        self.reset()
        low, high = action_bounds(self.raw.action_space)
        self.step(((low + high) / 2).astype(self.raw.action_space.dtype))
        return self

    def reset(self, seed: int | None = None) -> np.ndarray:
        if seed is None:
            seed, self._seed = self._seed, None
        obs, _ = self.raw.reset(seed=seed)
        self._obs = flat(obs)
        return self._obs

    def step(self, action: np.ndarray) -> Step:
        obs, reward, terminated, truncated, info = self.raw.step(action)
        signals = self.observe(action, obs, info)
        return Step(self._next_obs, float(reward), bool(terminated), bool(truncated), signals)

    def observe(self, action, obs, info: dict) -> dict[str, np.ndarray]:
        """Read every signal after a step that someone else ran on `raw`."""
        self._action = np.asarray(action, dtype=np.float64)  # signals copy what they read
        self._next_obs, self._info = flat(obs), info
        signals = self.read_signals()
        self._obs = self._next_obs
        return signals

    def observe_reset(self, obs) -> None:
        self._obs = flat(obs)

    def resolve(self, expr: ast.Expr) -> Getter | None:
        if isinstance(expr, ast.Name):
            getters = {"action": lambda: self._action, "obs": lambda: self._obs, "next_obs": lambda: self._next_obs}
            if expr.id in getters:
                return getters[expr.id]
            if expr.id in _BUILTINS:
                raise fail(E_UNKNOWN_SOURCE, f"'{expr.id}' needs a key after it", expr.span,
                           f"e.g. {expr.id}.{'x_velocity' if expr.id == 'info' else 'qpos'}")
            raise fail(E_UNKNOWN_SOURCE, f"unknown gymnasium source '{expr.id}'", expr.span,
                       choices_hint(expr.id, _BUILTINS, "sources"))
        if isinstance(expr, ast.Attribute) and isinstance(expr.value, ast.Name):
            if expr.value.id == "info":
                return self._info_key(expr)
            if expr.value.id == "data":
                return self._data_field(expr)
        if isinstance(expr, (ast.Attribute, ast.Call)):
            raise fail(E_UNKNOWN_SOURCE, f"'{dotted(expr)}' is not a gymnasium source", expr.span,
                       "use info.<key>, data.<field>, action, obs or next_obs")
        return None

    def _info_key(self, expr: ast.Attribute) -> Getter:
        numeric = [k for k, v in self._info.items() if np.asarray(v).dtype.kind in "biuf"]
        if expr.attr not in numeric:
            raise fail(E_UNKNOWN_SOURCE, f"{self.raw.spec.id} has no numeric info key '{expr.attr}'",
                       expr.span, choices_hint(expr.attr, numeric, "info keys"))
        key = expr.attr
        return lambda: self._info[key]

    def _data_field(self, expr: ast.Attribute) -> Getter:
        data = getattr(self.raw.unwrapped, "data", None)
        if data is None:
            raise fail(E_UNKNOWN_SOURCE, f"{self.raw.spec.id} is not a MuJoCo env: it has no data.*", expr.span,
                       "use info.<key>, action, obs or next_obs")
        fields = [f for f in dir(data) if not f.startswith("_") and isinstance(getattr(data, f), np.ndarray)]
        if expr.attr not in fields:
            raise fail(E_UNKNOWN_SOURCE, f"MjData has no array field '{expr.attr}'", expr.span,
                       choices_hint(expr.attr, fields, "fields"))
        array = getattr(data, expr.attr)  # a view into MjData's memory, valid for the env's life
        return lambda: array


class GymBinding(Binding):
    kind = "gym"
    default_action_repeat = 1

    def __init__(self, env_id: str) -> None:
        probe = GymEnv(env_id, seed=0).probe()
        super().__init__(probe)
        self.id = env_id
        self.action_shape = tuple(probe.raw.action_space.shape)
        self.action_low, self.action_high = action_bounds(probe.raw.action_space)
        self.obs_shape = tuple(flat(probe.raw.observation_space.sample()).shape)

    def _new_env(self, seed: int) -> GymEnv:
        return GymEnv(self.id, seed, info=self._probe._info)

    def wrap(self, env, signals: dict[str, ast.Expr]) -> GymEnv:
        """Attach a spec's signals to an existing env instance of this id."""
        return GymEnv(self.id, None, env=env, info=self._probe._info).attach(signals)
