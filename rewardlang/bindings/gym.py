"""gymnasium bindings: `env gym("HalfCheetah-v5")`, any registered id.

Sources (all read right after each `env.step`):

    info.x_velocity        a key of the info dict that step returns (checked by a probe step)
    data.qpos[0]           any array field of the MuJoCo `MjData` (qpos, qvel, ctrl, cfrc_ext,
    data.cfrc_ext          xpos, ...); a field with two axes is indexed by row first (data.xpos[1]
                           is body 1's position), and flattened in C order where it is read whole
    data.xpos.torso        the rows of one named body, geom, site, camera, light, actuator, joint
    data.qpos["rooty"]     or sensor (as dm_control's physics.named.data): data.site_xpos.<site>,
                           data.qvel.<joint>, data.sensordata.<sensor>, data.ctrl.<actuator>
    unwrapped.<attr>       a numeric attribute of the env itself (`env.unwrapped`), for envs
    state                  without MjData: Pendulum's `state` is (theta, theta dot), CartPole's
                           (x, x dot, theta, theta dot); `state` is short for unwrapped.state.
                           Its shape is the probe's after a step, and must not change
    action                 the action given to step
    obs, next_obs          the observations before and after the step
    obs[0], obs["key"]     an entry of a Tuple or Dict space

How each kind of space reads (a Discrete action is a scalar, a Box is flattened, ...) is in
`spaces.py`. An env that cannot be made (a missing optional dependency such as Box2D, a version the
installed gymnasium no longer supports) is an error at the env line.

Ranges the checker may rely on: actions within the action space (checked at each step), `data.ctrl`
within them too (MuJoCo envs set the control to the action), observations of finite spaces and of
integer Boxes, and the MjData facts of `mujoco_facts.py`.
"""

from __future__ import annotations

import re

import gymnasium
import numpy as np

from rewardlang import ast
from rewardlang.bindings import spaces
from rewardlang.bindings.base import Binding, BoundEnv, Step, check_action
from rewardlang.bindings.kinds import KINDS
from rewardlang.bindings.mujoco_facts import ROTATIONS, ctrl_bounds, field_bounds, rotation
from rewardlang.bindings.quiet import without_settotalmass_warning
from rewardlang.bindings.sources import (
    E_BAD_INDEX, E_BAD_SIGNAL, E_ENV_UNAVAILABLE, E_UNKNOWN_ENV, E_UNKNOWN_SOURCE, Getter, Known, choices_hint,
    constant, dotted, fail, root_of)

_ROOTS = KINDS["gym"].roots
_SPACES = ("action", "obs", "next_obs")
_EXTRAS = {"box2d": "box2d", "classic_control": "classic-control", "toy_text": "toy-text", "mujoco": "mujoco",
           "phys2d": "jax", "tabular": "jax"}  # gymnasium.envs.<group> -> its pip extra


def check_ref(args: tuple[str, ...], span: ast.Span) -> None:
    if len(args) != 1:
        raise fail(E_UNKNOWN_ENV, "gym(...) takes one environment id", span, 'e.g. env gym("HalfCheetah-v5")')
    if args[0] not in gymnasium.envs.registry:
        raise fail(E_UNKNOWN_ENV, f"unknown gymnasium environment '{args[0]}'", span,
                   choices_hint(args[0], gymnasium.envs.registry, "environments"))


def make(env_id: str, span: ast.Span):
    """`gymnasium.make(env_id)`; SpecError at the env line if this installation cannot make it."""
    try:
        with without_settotalmass_warning():
            return gymnasium.make(env_id)
    except (ImportError, gymnasium.error.DependencyNotInstalled) as err:
        newer = _replacement(env_id)
        if newer is not None:
            raise fail(E_UNKNOWN_ENV, f"{env_id} is not supported by the installed gymnasium: {err}", span,
                       f"use {newer}, the newest version") from None
        raise fail(E_ENV_UNAVAILABLE, f"{env_id} needs a package that is not installed: {err}", span,
                   _install_hint(env_id, str(err))) from None
    except Exception as err:
        raise fail(E_ENV_UNAVAILABLE, f"gymnasium.make('{env_id}') failed: {type(err).__name__}: {err}", span,
                   "an env that needs arguments cannot be declared by id alone") from None


def _replacement(env_id: str) -> str | None:
    """The newest registered version of the same env, if it is made by other code than this one."""
    spec = gymnasium.envs.registry[env_id]
    versions = [s for s in gymnasium.envs.registry.values()
                if s.namespace == spec.namespace and s.name == spec.name and (s.version or 0) > (spec.version or 0)]
    newest = max(versions, key=lambda s: s.version, default=None)
    return newest.id if newest is not None and newest.entry_point != spec.entry_point else None


def _install_hint(env_id: str, message: str) -> str:
    """The gymnasium extra of the env's group, else the install command gymnasium's message names."""
    entry = gymnasium.envs.registry[env_id].entry_point
    parts = entry.split(":")[0].split(".") if isinstance(entry, str) else []
    if parts[:2] == ["gymnasium", "envs"] and len(parts) > 2 and parts[2] in _EXTRAS:
        return f'pip install "gymnasium[{_EXTRAS[parts[2]]}]"'
    named = re.search(r"pip install [^`']+", message)
    return named.group(0).strip() if named else "install the package the message names"


class GymEnv(BoundEnv):
    """One gymnasium env; `env` wraps an existing instance (the user-facing wrapper does that)."""

    def __init__(self, env_id: str, seed: int | None, env=None, info: dict | None = None,
                 attributes: dict | None = None) -> None:
        super().__init__()
        self.raw = env if env is not None else make(env_id, ast.Span.unknown())
        self._seed = seed
        self._info: dict = dict(info or {})  # a template until the first step, so keys resolve
        self._attributes = attributes  # the probe's numeric attributes' shapes, set before a reset here
        self._spaces = {"action": self.raw.action_space, "obs": self.raw.observation_space,
                        "next_obs": self.raw.observation_space}
        self._flat = {name: spaces.flat(space) for name, space in self._spaces.items()}
        self._raw = {name: spaces.middle(space) for name, space in self._spaces.items()}  # until the first step
        self._values = {name: self._read(name, value) for name, value in self._raw.items()}

    def _read(self, name: str, value):
        """The flat float64 value of a space's value, or the value itself if the space has no flat form."""
        form = self._flat[name]
        return form.read(value) if form is not None else value

    def probe(self, span: ast.Span) -> "GymEnv":
        """Reset and take one step, so that info keys and data are real; SpecError if that fails."""
        try:
            self.reset()
            self.step(spaces.middle(self.raw.action_space))
        except Exception as err:
            raise fail(E_ENV_UNAVAILABLE, f"{self.raw.spec.id} fails on reset or step: {type(err).__name__}: {err}",
                       span) from None
        self._attributes = {k: np.shape(v) for k, v in vars(self.raw.unwrapped).items()
                            if not k.startswith("_") and _numeric(v)}
        return self

    def reset(self, seed: int | None = None):
        if seed is None:
            seed, self._seed = self._seed, None
        obs, _ = self.raw.reset(seed=seed)
        self.observe_reset(obs)
        return self._values["obs"]

    def step(self, action) -> Step:
        self.check(action)
        obs, reward, terminated, truncated, info = self.raw.step(action)
        signals = self.observe(action, obs, info)
        return Step(self._values["next_obs"], float(reward), bool(terminated), bool(truncated), signals)

    def check(self, action) -> None:
        """ValueError if `action` lies outside the action space's bounds (see `check_action`)."""
        form = self._flat["action"]
        if form is not None:
            check_action(form.read(action), form.low, form.high)

    def observe(self, action, obs, info: dict) -> dict[str, np.ndarray]:
        """Read every signal after a step that someone else ran on `raw`."""
        self._set("action", action)
        self._set("next_obs", obs)
        self._info = info
        signals = self.read_signals()
        self._raw["obs"], self._values["obs"] = self._raw["next_obs"], self._values["next_obs"]
        return signals

    def observe_reset(self, obs) -> None:
        self._set("obs", obs)

    def _set(self, name: str, value) -> None:
        self._raw[name], self._values[name] = value, self._read(name, value)

    # -- sources ---------------------------------------------------------------------------

    def resolve(self, expr: ast.Expr) -> Getter | Known | None:
        root = root_of(expr)
        if root is not None and root.id not in _ROOTS:
            raise fail(E_UNKNOWN_SOURCE, f"unknown gymnasium source '{root.id}'", root.span,
                       choices_hint(root.id, _ROOTS, "sources"))
        if isinstance(expr, ast.Name) and expr.id in _SPACES:
            return self._space_value(expr)
        if isinstance(expr, ast.Name) and expr.id == "state":
            return self._attribute_of_env("state", expr.span)
        if isinstance(expr, ast.Attribute) and isinstance(expr.value, ast.Name) and expr.value.id == "unwrapped":
            return self._attribute_of_env(expr.attr, expr.span)
        if isinstance(expr, ast.Index) and _data_path(expr.value) and isinstance(expr.index, ast.String):
            return self._named_row(_data_path(expr.value), expr.index.value, expr.index.span)
        if isinstance(expr, ast.Attribute) and _data_path(expr.value):
            return self._named_row(_data_path(expr.value), expr.attr, expr.span)
        if isinstance(expr, ast.Index):
            return self._entry(expr)
        if isinstance(expr, ast.Name):
            example = {"info": "x_velocity", "data": "qpos", "unwrapped": "state"}[expr.id]
            raise fail(E_UNKNOWN_SOURCE, f"'{expr.id}' needs a key after it", expr.span, f"e.g. {expr.id}.{example}")
        if isinstance(expr, ast.Attribute) and isinstance(expr.value, ast.Name):
            if expr.value.id == "info":
                return self._info_key(expr)
            if expr.value.id == "data":
                return self._data_field(expr)
        if isinstance(expr, (ast.Attribute, ast.Call)):
            raise fail(E_UNKNOWN_SOURCE, f"'{dotted(expr)}' is not a gymnasium source", expr.span,
                       "use info.<key>, data.<field>, unwrapped.<attr>, state, action, obs or next_obs")
        return None

    def _space_value(self, expr: ast.Name) -> Known:
        name, form, space = expr.id, self._flat[expr.id], self._spaces[expr.id]
        if form is None:
            raise fail(E_BAD_SIGNAL, f"{name} of {self.raw.spec.id} has no single numeric value: its space is "
                       f"{spaces.describe(space)}", expr.span, spaces.selector_hint(name, space))
        values = self._values
        return Known(lambda: values[name], form.low, form.high)

    def _entry(self, expr: ast.Index) -> Known | None:
        """`obs[0]`, `obs["key"]`, `obs["a"][1]`: an entry of a Tuple or Dict space; None for an index
        into a flat value, which the caller handles like any array index."""
        found = self._structured(expr)
        if found is None:
            return None
        get, space = found
        form = spaces.flat(space)
        if form is None:
            raise fail(E_BAD_SIGNAL, f"'{dotted(expr)}' has no single numeric value: its space is "
                       f"{spaces.describe(space)}", expr.span, spaces.selector_hint(dotted(expr), space))
        return Known(lambda: form.read(get()), form.low, form.high)

    def _structured(self, expr: ast.Expr):
        """(raw getter, space) of a chain of entries into a space with entries, else None."""
        if isinstance(expr, ast.Name):
            if expr.id not in _SPACES:
                return None
            raw, name = self._raw, expr.id
            return (lambda: raw[name]), self._spaces[name]
        if not isinstance(expr, ast.Index):
            return None
        parent = self._structured(expr.value)
        keys = spaces.entries(parent[1]) if parent is not None else None
        if not keys:
            return None
        key = expr.index.value if isinstance(expr.index, ast.String) else constant(expr.index)
        what = dotted(expr.value)
        if key is None:
            raise fail(E_BAD_INDEX, "an entry is selected by a literal integer or string", expr.index.span,
                       spaces.selector_hint(what, parent[1]))
        if key not in keys:
            code = E_UNKNOWN_SOURCE if isinstance(keys[0], str) else E_BAD_INDEX
            raise fail(code, f"{what} has no entry {key!r}", expr.index.span, spaces.selector_hint(what, parent[1]))
        key = key if isinstance(key, str) else int(key)
        get = parent[0]
        return (lambda: get()[key]), parent[1][key]

    def _attribute_of_env(self, attr: str, span: ast.Span) -> Getter:
        """`unwrapped.<attr>`: a numeric attribute of the env itself, copied at each read."""
        env, shapes = self.raw.unwrapped, self._attributes or {}
        if attr not in shapes:
            has = f"{type(env).__name__} has no numeric attribute '{attr}'"
            hint = "a MuJoCo env's state is data.qpos and data.qvel" if attr == "state" and hasattr(env, "data") \
                else choices_hint(attr, shapes, "numeric attributes") if shapes \
                else "this env keeps no numeric attributes: read obs, info.<key> or data.<field>"
            raise fail(E_UNKNOWN_SOURCE, has, span, hint)
        shape = shapes[attr]

        def get():
            value = getattr(env, attr, None)
            if value is None:  # an env not reset yet (many set their state in reset)
                return np.zeros(shape)
            value = np.array(value, dtype=np.float64)
            if value.shape != shape:
                raise ValueError(f"{type(env).__name__}.{attr} changed shape from {shape} to {value.shape}")
            return value

        return get

    def _info_key(self, expr: ast.Attribute) -> Getter:
        numeric = [k for k, v in self._info.items() if np.asarray(v).dtype.kind in "biuf"]
        if expr.attr not in numeric:
            raise fail(E_UNKNOWN_SOURCE, f"{self.raw.spec.id} has no numeric info key '{expr.attr}'",
                       expr.span, choices_hint(expr.attr, numeric, "info keys"))
        key = expr.attr
        return lambda: self._info[key]

    def _named_row(self, field: str, name: str, span: ast.Span) -> Known:
        """`data.xpos.torso`, `data.qpos["rooty"]`, `data.sensordata.<sensor>`: the rows of an MjData
        field that belong to one named body, geom, site, camera, light, actuator, joint or sensor,
        found once in the model's names (as dm_control's `physics.named.data`)."""
        import mujoco

        known = self._data_field(ast.Attribute(ast.Name("data", span), field, span))
        model = self.raw.unwrapped.model
        kind = _ROW_KINDS.get(field) or next((k for k, fields in _ROW_FIELDS.items() if field in fields), None)
        if kind is None:
            raise fail(E_UNKNOWN_SOURCE, f"data.{field} has no named rows", span,
                       "names select rows of body, geom, site, camera, light, actuator, joint and sensor "
                       "fields (xpos, geom_xpos, site_xpos, ctrl, qpos, qvel, sensordata, ...)")
        obj, count = _OBJECTS[kind]
        names = [mujoco.mj_id2name(model, getattr(mujoco.mjtObj, obj), i) for i in range(getattr(model, count))]
        if name not in names:
            article = "an" if kind[0] in "aeiou" else "a"
            named = [n for n in names if n]
            hint = choices_hint(name, named, f"{kind}s") if named else (
                f"the model's {kind}s have no names: index data.{field} by row" if names else f"the model has no {kind}s")
            raise fail(E_UNKNOWN_SOURCE, f"'{name}' is not {article} {kind} of {self.raw.spec.id}", span, hint)
        i = names.index(name)
        rows = _rows(model, kind, field, i)
        array, low, high = getattr(self.raw.unwrapped.data, field), known.low, known.high
        get = rotation(lambda: array[rows]) if field in ROTATIONS else (lambda: array[rows])
        flat = np.broadcast_to(low, array.shape)[rows], np.broadcast_to(high, array.shape)[rows]
        return Known(get, *flat)

    def _data_field(self, expr: ast.Attribute) -> Known:
        data = getattr(self.raw.unwrapped, "data", None)
        model = getattr(self.raw.unwrapped, "model", None)
        if data is None or model is None:
            raise fail(E_UNKNOWN_SOURCE, f"{self.raw.spec.id} is not a MuJoCo env: it has no data.*", expr.span,
                       "use info.<key>, action, obs or next_obs")
        fields = [f for f in dir(data) if not f.startswith("_") and isinstance(getattr(data, f), np.ndarray)]
        if expr.attr not in fields:
            raise fail(E_UNKNOWN_SOURCE, f"MjData has no array field '{expr.attr}'", expr.span,
                       choices_hint(expr.attr, fields, "fields"))
        array = getattr(data, expr.attr)  # a view into MjData's memory, valid for the env's life
        if expr.attr in ROTATIONS:
            return Known(rotation(lambda: array), -1.0, 1.0)
        if expr.attr == "ctrl":
            form = self._flat["action"]
            bounds = ctrl_bounds(model, form.low, form.high) if form is not None else (-np.inf, np.inf)
        else:
            bounds = field_bounds(model, expr.attr)
        return Known(lambda: array, *bounds)


class GymBinding(Binding):
    kind = "gym"
    default_action_repeat = 1
    episodic = True
    renders = False

    def __init__(self, env_id: str, span: ast.Span | None = None) -> None:
        span = span or ast.Span.unknown()
        probe = GymEnv(env_id, seed=0, env=make(env_id, span)).probe(span)
        super().__init__(probe)
        self.id = env_id
        self.action_space = probe.raw.action_space
        action, obs = spaces.flat(self.action_space), spaces.flat(probe.raw.observation_space)
        self.action_shape = action.shape if action is not None else None  # None: a Tuple or Dict space
        self.action_low, self.action_high = (action.low, action.high) if action is not None else (None, None)
        self.obs_shape = obs.shape if obs is not None else None

    def sample_action(self, rng: np.random.Generator):
        return spaces.sample(self.action_space, rng)

    def _new_env(self, seed: int) -> GymEnv:
        return GymEnv(self.id, seed, info=self._probe._info, attributes=self._probe._attributes)

    def wrap(self, env, signals: dict[str, ast.Expr]) -> GymEnv:
        """Attach a spec's signals to an existing env instance of this id."""
        return GymEnv(self.id, None, env=env, info=self._probe._info,
                      attributes=self._probe._attributes).attach(signals)


def _numeric(value) -> bool:
    """A number or an array of them (as a tuple or list too): what `unwrapped.<attr>` may read."""
    if value is None or isinstance(value, (str, bytes, dict)) or callable(value):
        return False
    try:
        return np.asarray(value).dtype.kind in "biuf"
    except (ValueError, TypeError):
        return False


def _data_path(expr: ast.Expr) -> str | None:
    """The field of `data.<field>`, or None."""
    if isinstance(expr, ast.Attribute) and isinstance(expr.value, ast.Name) and expr.value.id == "data":
        return expr.attr
    return None


_ROW_FIELDS = {  # MjData fields whose rows are one per object of a kind
    "body": ("xpos", "xquat", "xmat", "xipos", "ximat", "subtree_com", "subtree_linvel", "subtree_angmom",
             "cinert", "cvel", "cacc", "cfrc_int", "cfrc_ext", "xfrc_applied"),
    "geom": ("geom_xpos", "geom_xmat"), "site": ("site_xpos", "site_xmat"), "camera": ("cam_xpos", "cam_xmat"),
    "light": ("light_xpos", "light_xdir"), "actuator": ("ctrl", "act", "actuator_force", "actuator_length",
                                                         "actuator_velocity"),
}
_ROW_KINDS = {"qpos": "joint", "qvel": "joint", "qacc": "joint", "qfrc_applied": "joint", "qfrc_actuator": "joint",
              "qfrc_passive": "joint", "qfrc_bias": "joint", "qfrc_constraint": "joint", "sensordata": "sensor"}
_OBJECTS = {"body": ("mjOBJ_BODY", "nbody"), "geom": ("mjOBJ_GEOM", "ngeom"), "site": ("mjOBJ_SITE", "nsite"),
            "camera": ("mjOBJ_CAMERA", "ncam"), "light": ("mjOBJ_LIGHT", "nlight"),
            "actuator": ("mjOBJ_ACTUATOR", "nu"), "joint": ("mjOBJ_JOINT", "njnt"), "sensor": ("mjOBJ_SENSOR", "nsensor")}


def _rows(model, kind: str, field: str, i: int):
    """The index into `data.<field>` of object i: its row, or a joint's or sensor's slice of a flat
    field (a free joint's 7 positions and 6 velocities, a ball's 4 and 3, a hinge or slide one)."""
    if kind == "sensor":
        start = int(model.sensor_adr[i])
        return slice(start, start + int(model.sensor_dim[i]))
    if kind == "joint":
        kind_of = int(model.jnt_type[i])  # mjJNT_FREE 0, BALL 1, SLIDE 2, HINGE 3
        if field == "qpos":
            start, width = int(model.jnt_qposadr[i]), (7, 4, 1, 1)[kind_of]
        else:
            start, width = int(model.jnt_dofadr[i]), (6, 3, 1, 1)[kind_of]
        return start if width == 1 else slice(start, start + width)
    return i


BINDING = GymBinding
