"""dm_control suite bindings: `env dmc("domain", "task")`.

Sources (all read after each env step, from the same physics state the task's reward sees):

    physics.height()                  a method of the task's Physics class (found by introspection),
    physics.some_method(0.5)          with literal arguments where it takes some
    physics.named.data.xpos.torso     a named row of any `physics.named.data` field
    physics.data.qpos                 a raw `physics.data` field
    sensor.torso_subtreelinvel        short for physics.named.data.sensordata.<name>
    qpos.rootz, qvel.rootx            a joint's entries; qpos / qvel alone are the whole vectors
    sensor["touch"], body["torso"]    names may also be given as strings; one-entry rows (a hinge
                                      joint, a 1-D sensor) read as scalars
    body.torso                        short for physics.named.data.xpos.<name> (world position)
    control                           physics.control(), the control applied in this step
    action, obs, next_obs             the action given to step, the observations around it (flat)

Task constants (target speeds, stand heights) are not sources: they are constants in the spec.

Ranges the checker may rely on (facts of MuJoCo and of the task code, each tested on rollouts and
random physics states): actions within the action spec (checked at each step) and `control`
within `actuator_ctrlrange` where an actuator is limited (the action is what the task sets);
entries of rotation matrices and unit quaternions (`xmat`, `site_xmat`, `xquat`, ...) and the task
methods that return them (`*_upright`, `pole_angle_cosine`, ...) within [-1, 1] (read clipped to
it, as rounding can overshoot by an ulp); sensors with a `cutoff`, which MuJoCo clamps to it;
`physics.time()` >= 0. Joint positions get no range: MuJoCo does not hard-enforce joint limits.
"""

from __future__ import annotations

import gc
import inspect
import operator
import os
import sys
from collections.abc import Mapping

import numpy as np

from rewardlang import ast
from rewardlang.bindings.base import Binding, BoundEnv, Step, check_action
from rewardlang.bindings.kinds import KINDS
from rewardlang.bindings.mujoco_facts import ROTATIONS, ctrl_bounds, field_bounds, rotation
from rewardlang.bindings.quiet import without_settotalmass_warning
from rewardlang.bindings.sources import (
    E_BAD_CALL, E_ENV_UNAVAILABLE, E_UNKNOWN_ENV, E_UNKNOWN_SOURCE, Getter, Known, choices_hint, constant, dotted, fail,
    is_named_index, root_of)

_BASE_METHODS = ("control", "activation", "state", "position", "velocity", "time")
_SHORTHANDS = {"sensor": "sensordata", "body": "xpos", "qpos": "qpos", "qvel": "qvel"}
_ROOTS = KINDS["dmc"].roots
_ROTATION_METHODS = {  # task methods that return rotation-matrix entries (read in dm_control/suite)
    "acrobot": ("horizontal", "vertical"),
    "cartpole": ("pole_angle_cosine",),
    "dog": ("z_projection", "upright"),
    "fish": ("upright",),
    "humanoid": ("torso_upright", "torso_vertical_orientation"),
    "humanoid_CMU": ("thorax_upright", "torso_vertical_orientation"),
    "pendulum": ("pole_vertical", "pole_orientation"),
    "quadruped": ("torso_upright",),
    "walker": ("torso_upright", "orientations"),
}


def suite_module():
    """dm_control's suite. Rewards need no rendering: on a machine without a display, load it with
    no OpenGL backend (unless the user chose one) instead of letting GLFW warn on import. The
    choice is not left in the environment, so what renders later can still pick a backend."""
    if "MUJOCO_GL" in os.environ or os.environ.get("DISPLAY"):
        from dm_control import suite

        return suite
    os.environ["MUJOCO_GL"] = "disable"
    try:
        from dm_control import suite
    finally:
        del os.environ["MUJOCO_GL"]
    return suite


def load(domain: str, task: str, seed: int):
    suite = suite_module()
    with without_settotalmass_warning():
        return suite.load(domain, task, task_kwargs={"random": seed})


def check_ref(args: tuple[str, ...], span: ast.Span) -> None:
    """Unknown domain or task -> SpecError at the env declaration."""
    suite = suite_module()

    if len(args) != 2:
        raise fail(E_UNKNOWN_ENV, "dmc(...) takes a domain and a task", span, 'e.g. env dmc("hopper", "hop")')
    domain, task = args
    domains = {d for d, _ in suite.ALL_TASKS}
    if domain not in domains:
        raise fail(E_UNKNOWN_ENV, f"unknown dm_control domain '{domain}'", span,
                   choices_hint(domain, domains, "domains"))
    tasks = {t for d, t in suite.ALL_TASKS if d == domain}
    if task not in tasks:
        raise fail(E_UNKNOWN_ENV, f"domain '{domain}' has no task '{task}'", span,
                   choices_hint(task, tasks, f"{domain} tasks"))


def flat(observation: Mapping) -> np.ndarray:
    return np.concatenate([np.asarray(v, dtype=np.float64).ravel() for v in observation.values()])


def flattener(observation: Mapping):
    """`flat`, or a plain concatenate where every entry is already a float64 vector (most tasks)."""
    if all(isinstance(v, np.ndarray) and v.ndim == 1 and v.dtype == np.float64 for v in observation.values()):
        return lambda obs: np.concatenate(tuple(obs.values()))
    return flat


def physics_methods(physics) -> dict[str, object]:
    """Public methods the task's Physics subclass adds, plus a few of mujoco.Physics's own."""
    from dm_control import mujoco

    names = set(_BASE_METHODS)
    for cls in type(physics).__mro__:
        if cls is mujoco.Physics:
            break
        names.update(n for n, v in vars(cls).items() if not n.startswith("_") and inspect.isfunction(v))
    return {n: getattr(physics, n) for n in sorted(names)}


class DmcEnv(BoundEnv):
    def __init__(self, domain: str, task: str, seed: int) -> None:
        super().__init__()
        self.raw = load(domain, task, seed)
        self._physics = self.raw.physics
        self._methods = physics_methods(self._physics)
        spec = self.raw.action_spec()
        self._action = np.zeros(spec.shape)
        self._action_bounds = tuple(np.broadcast_to(b, spec.shape).astype(np.float64)
                                    for b in (spec.minimum, spec.maximum))
        first = self.raw.reset().observation
        self._flat = flattener(first)
        self._obs = flat(first)
        self._next_obs = self._obs
        self._ended = False

    # -- stepping --------------------------------------------------------------------------

    def reset(self, seed: int | None = None) -> np.ndarray:
        if seed is not None:
            self.raw.task.random.seed(seed)
        self._obs = self._flat(self.raw.reset().observation)
        self._ended = False
        return self._obs

    def step(self, action: np.ndarray) -> Step:
        if self._ended:  # dm_control would silently start a new episode and return no reward
            raise RuntimeError("the episode has ended: call reset() before step()")
        self._action = check_action(np.asarray(action, dtype=np.float64), *self._action_bounds)
        ts = self.raw.step(self._action)  # signals copy what they read
        self._next_obs = self._flat(ts.observation)
        signals = self.read_signals()
        self._obs = self._next_obs
        self._ended = ts.last()
        terminated = self._ended and ts.discount == 0
        return Step(self._next_obs, float(ts.reward), terminated, self._ended and not terminated, signals)

    def refresh_observation(self) -> None:
        """The observations after the physics state was set from outside (`rollout.random_states`):
        `obs` and `next_obs` both read that state's."""
        self._obs = self._next_obs = self._flat(self.raw.task.get_observation(self._physics))

    # -- sources ---------------------------------------------------------------------------

    def resolve(self, expr: ast.Expr) -> Getter | Known | None:
        root = root_of(expr)
        if root is not None and root.id not in _ROOTS:
            raise fail(E_UNKNOWN_SOURCE, f"unknown dm_control source '{root.id}'", root.span,
                       choices_hint(root.id, _ROOTS, "sources"))
        if isinstance(expr, ast.Index):
            return self._named_index(expr) if is_named_index(expr) else None
        if isinstance(expr, ast.Name):
            return self._name(expr)
        if isinstance(expr, ast.Call):
            return self._call(expr)
        if isinstance(expr, ast.Attribute):
            return self._attribute(expr)
        return None

    def _name(self, expr: ast.Name) -> Getter | Known:
        data = self._physics.data
        getters = {
            "action": Known(lambda: self._action, *self._action_bounds),
            "obs": lambda: self._obs,
            "next_obs": lambda: self._next_obs,
            "control": Known(self._physics.control, *self._ctrl_bounds()),
            "qpos": lambda: data.qpos,
            "qvel": lambda: data.qvel,
        }
        if expr.id in getters:
            return getters[expr.id]
        raise fail(E_UNKNOWN_SOURCE, f"'{expr.id}' needs a name or method after it", expr.span,
                   "e.g. physics.height(), sensor.<name>, body.<name>")

    def _call(self, expr: ast.Call) -> Getter:
        func = expr.func
        if not (isinstance(func, ast.Attribute) and isinstance(func.value, ast.Name) and func.value.id == "physics"):
            raise fail(E_UNKNOWN_SOURCE, f"'{dotted(func)}' is not a physics method", expr.span,
                       "sources call methods of the task's Physics: physics.<method>()")
        method = self._method(func)
        args = tuple(_literal(a) for a in expr.args)
        kwargs = {k.name: _literal(k.value) for k in expr.kwargs}
        try:
            inspect.signature(method).bind(*args, **kwargs)
        except TypeError as err:
            raise fail(E_BAD_CALL, f"physics.{func.attr}{inspect.signature(method)}: {err}", expr.span) from None
        get = (lambda: method(*args, **kwargs)) if args or kwargs else method
        domain = type(self._physics).__module__.rsplit(".", 1)[-1]
        if func.attr in _ROTATION_METHODS.get(domain, ()):
            return Known(rotation(get), -1.0, 1.0)
        if func.attr == "time":
            return Known(get, 0.0)
        if func.attr == "control":
            return Known(get, *self._ctrl_bounds())
        return get

    def _method(self, func: ast.Attribute):
        if func.attr not in self._methods:
            raise fail(E_UNKNOWN_SOURCE, f"{type(self._physics).__module__}.Physics has no method '{func.attr}'",
                       func.span, choices_hint(func.attr, self._methods, "methods"))
        return self._methods[func.attr]

    def _attribute(self, expr: ast.Attribute) -> Getter:
        path = _path(expr) or []
        field = _named_field(path[:-1])
        if field is not None:
            return self._named(field, path[-1], expr.span)
        if path[:2] == ["physics", "data"] and len(path) == 3:
            return self._field(path[2], expr.span)
        if path[:3] == ["physics", "named", "data"] and len(path) == 4:
            return self._field(path[3], expr.span)
        if path[:1] == ["physics"] and len(path) == 2:
            self._method(expr)
            raise fail(E_BAD_CALL, f"physics.{path[1]} is a method", expr.span, f"call it: physics.{path[1]}()")
        raise fail(E_UNKNOWN_SOURCE, f"'{dotted(expr)}' is not a dm_control source", expr.span,
                   "use physics.<method>(), physics.named.data.<field>.<name>, sensor.<name>, body.<name>, "
                   "qpos.<joint>")

    def _named_index(self, expr: ast.Index) -> Getter:
        """`sensor["touch"]`, `physics.named.data.xpos["torso"]`."""
        field = _named_field(_path(expr.value) or [])
        if field is None:
            raise fail(E_UNKNOWN_SOURCE, f"'{dotted(expr.value)}' has no named entries", expr.span,
                       "names select rows of sensor, body, qpos, qvel or physics.named.data.<field>")
        return self._named(field, expr.index.value, expr.span)

    def _field(self, field: str, span: ast.Span) -> Known:
        fields = self._physics.named.data._asdict()
        if field not in fields:
            raise fail(E_UNKNOWN_SOURCE, f"physics.data has no field '{field}'", span,
                       choices_hint(field, fields, "fields"))
        data = self._physics.data
        get = (lambda: getattr(data, field))
        return Known(rotation(get) if field in ROTATIONS else get, *self._field_bounds(field))

    def _field_bounds(self, field: str) -> tuple:
        if field == "ctrl":
            return self._ctrl_bounds()
        return field_bounds(self._physics.model, field)

    def _ctrl_bounds(self) -> tuple:
        return ctrl_bounds(self._physics.model, *self._action_bounds)

    def _named(self, field: str, name: str, span: ast.Span) -> Known:
        """A named row, resolved once to a numeric index: each read is a plain slice."""
        known, shape = self._field(field, span), getattr(self._physics.data, field).shape
        low, high = (np.broadcast_to(b, shape) for b in (known.low, known.high))
        indexer = getattr(self._physics.named.data, field)
        names = [n for n in indexer.axes.row.names if n]
        if name not in names:
            kind = {"sensordata": "sensors", "xpos": "bodies", "qpos": "joints", "qvel": "joints"}.get(field, "names")
            raise fail(E_UNKNOWN_SOURCE, f"'{name}' is not a name in {field}", span, choices_hint(name, names, kind))
        index = _single(indexer._convert_key(name))
        read = operator.attrgetter(field)
        data = self._physics.data
        get = (lambda: read(data)[index])
        return Known(rotation(get) if field in ROTATIONS else get, low[index], high[index])


def _single(index):
    """A one-entry named row (a hinge joint, a 1-D sensor) reads as a scalar."""
    if isinstance(index, slice) and index.step in (None, 1) and index.stop - index.start == 1:
        return index.start
    return index


def _named_field(path: list[str]) -> str | None:
    """The `physics.named.data` field a path names rows of: `sensor` -> sensordata, ..."""
    if len(path) == 1 and path[0] in _SHORTHANDS:
        return _SHORTHANDS[path[0]]
    if len(path) == 4 and path[:3] == ["physics", "named", "data"]:
        return path[3]
    return None


def _path(expr: ast.Expr) -> list[str] | None:
    if isinstance(expr, ast.Name):
        return [expr.id]
    if isinstance(expr, ast.Attribute):
        head = _path(expr.value)
        return None if head is None else [*head, expr.attr]
    return None


def _literal(expr: ast.Expr) -> float | str:
    """A physics method's argument: a literal number or string (a site's or body's name)."""
    if isinstance(expr, ast.String):
        return expr.value
    value = constant(expr)
    if value is None:
        raise fail(E_BAD_CALL, "arguments of a physics method must be literal numbers or strings", expr.span,
                   "e.g. physics.site_distance(\"ball\", \"target_ball\")")
    return value


def _probe(domain: str, task: str, span: ast.Span) -> DmcEnv:
    """The probe env; SpecError at the env line if the task fails to load. A half-built renderer
    (a task that needs OpenGL) complains from its finalizer: that complaint is not shown."""
    hook, sys.unraisablehook = sys.unraisablehook, lambda _: None
    try:
        try:
            return DmcEnv(domain, task, seed=0)
        except Exception as err:
            failure = f"{type(err).__name__}: {err}"
        gc.collect()  # the failed load's objects are finalized here, while the hook is quiet
    finally:
        sys.unraisablehook = hook
    hint = ("this task renders: give MuJoCo an OpenGL backend, e.g. MUJOCO_GL=egl" if "OpenGL" in failure
            else "the task's own code failed to load it")
    raise fail(E_ENV_UNAVAILABLE, f"dm_control's {domain}-{task} fails to load: {failure}", span, hint)


class DmcBinding(Binding):
    kind = "dmc"
    default_action_repeat = 2
    episodic = False
    renders = True

    def __init__(self, domain: str, task: str, span: ast.Span | None = None) -> None:
        self._domain, self._task = domain, task
        probe = _probe(domain, task, span or ast.Span.unknown())
        super().__init__(probe)
        self.id = f"{domain}-{task}"
        spec = probe.raw.action_spec()
        self.action_shape = tuple(spec.shape)
        self.action_low = np.broadcast_to(spec.minimum, spec.shape).astype(np.float64)
        self.action_high = np.broadcast_to(spec.maximum, spec.shape).astype(np.float64)
        self.obs_shape = probe._obs.shape

    def _new_env(self, seed: int) -> DmcEnv:
        return DmcEnv(self._domain, self._task, seed)


BINDING = DmcBinding
