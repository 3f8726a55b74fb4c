"""A spec's reward on any gymnasium env, for use outside the trainer.

    env = RewardSpecWrapper(gymnasium.make("Hopper-v5"), "specs/gym/hopper.rew", family="prc")
    obs, reward, terminated, truncated, info = env.step(action)   # reward: the spec's nominal
    info["reward_terms"], info["stored"], info["psi"], info["family_rewards"]

    env = VectorRewardView(gymnasium.make("Hopper-v5"), "specs/gym/hopper.rew")  # or vector_reward=True
    obs, r_vec, ... = env.step(action)      # MO-Gymnasium style: one entry per term of the sum
    env.unwrapped.reward_space, env.reward_weights    # r_vec @ reward_weights == nominal reward (weights >= 0)

    env = rewardlang.gym.make("specs/dmc/cheetah_run.rew", family="prc")   # either kind of env

A dm_control task is a gymnasium env as `DmControlEnv(domain, task)` (registered as
`rewardlang/DmControl-v0`): flat float64 observations in the suite's order, the task's action
bounds, its own time limit (`truncated` at the end, `terminated` where the task ends an episode
with discount 0) and `render_mode="rgb_array"` (offscreen OpenGL chosen as for pixel
observations, `rewardlang.bindings.gl`). Wrap each env of a `gymnasium.vector.SyncVectorEnv`
to get batched rewards and stacked infos.
"""

from __future__ import annotations

from pathlib import Path

import gymnasium
import numpy as np

from rewardlang import ast
from rewardlang.diagnostics import SpecError, error
from rewardlang.spec import Spec

E_ENV_MISMATCH = "E806"
E_NOT_LINEAR = "E807"


class RewardSpecWrapper(gymnasium.Wrapper, gymnasium.utils.RecordConstructorArgs):
    """Replace the env's reward by a spec's nominal reward, exposing its parts in `info`.

    `info` gets `env_reward` (the env's own), `reward_terms` (each term under nominal params),
    `stored` (the per-step vector the replay would keep) and `psi` (the nominal parameters).
    An action outside the action space's bounds is refused (ValueError): the checker relied on them.
    With `family=` a finite family's name, `family_rewards` holds every member's reward (row 0 is
    the nominal), so counterfactual rewards come for free on the same step.

    With `vector_reward=True` (or `VectorRewardView`) the reward is instead the vector of a linear
    spec's terms (`sum(w * t, ...)`), MO-Gymnasium style: one unweighted entry per term, each to be
    maximised (a subtracted term's entry is its negative, `reward_signs`), `reward_space` bounding
    each by its term's proven static range, `reward_weights` the non-negative nominal weights, so
    `reward @ reward_weights` is the spec's nominal reward; `unwrapped.reward_dim` and
    `unwrapped.reward_space` are set as an MO-Gymnasium env has them.
    """

    def __init__(self, env: gymnasium.Env, spec: Spec | str | Path, family: str | None = None, seed: int = 0,
                 vector_reward: bool = False):
        import rewardlang
        from rewardlang.bindings import bind

        gymnasium.utils.RecordConstructorArgs.__init__(  # so that `env.spec` re-makes the wrapped env
            self, spec=spec, family=family, seed=seed, vector_reward=vector_reward, _disable_deepcopy=True)
        super().__init__(env)
        self.reward_spec = rewardlang.load(spec) if isinstance(spec, (str, Path)) else spec
        self.compiled = rewardlang.compile(self.reward_spec, seed=seed)
        self._check_env(env)
        signals = {name: s.expr for name, s in self.reward_spec.signals.items()}
        inner = env.unwrapped
        self._bound = _DmControlSignals(inner, signals) if isinstance(inner, DmControlEnv) else \
            bind(self.reward_spec.env).wrap(env, signals)
        self._members = None
        if family is not None:
            self._members = self.compiled.family(family).members
            if self._members is None:
                raise ValueError(f"family '{family}' is continuous: family_rewards needs a finite family")
        self.reward_terms: tuple[str, ...] = ()
        if vector_reward:
            self._vector_view()

    def _vector_view(self) -> None:
        """MO-Gymnasium's convention: every component is to be maximised and every weight is
        non-negative, so a term the spec subtracts (`-0.1 * control_cost`) enters as `-control_cost`
        with weight 0.1 (and `LinearReward`'s default equal weights do not reward the cost)."""
        self.reward_terms, weights = zip(*linear_terms(self.reward_spec))
        weights = np.asarray(weights, dtype=np.float64)
        self.reward_signs = np.where(weights < 0, -1.0, 1.0).astype(np.float32)
        self.reward_weights = np.abs(weights).astype(np.float32)
        lo, hi = (np.asarray(b, np.float64) for b in zip(*(self.reward_spec.terms[t].interval for t in self.reward_terms)))
        low, high = np.where(self.reward_signs > 0, lo, -hi), np.where(self.reward_signs > 0, hi, -lo)
        self.reward_space = gymnasium.spaces.Box(low.astype(np.float32), high.astype(np.float32))
        self.reward_dim = len(self.reward_terms)
        self.unwrapped.reward_space, self.unwrapped.reward_dim = self.reward_space, self.reward_dim

    def _check_env(self, env: gymnasium.Env) -> None:
        ref = self.reward_spec.env
        inner = env.unwrapped
        if isinstance(inner, DmControlEnv):
            found, same = f"dmc({inner.domain!r}, {inner.task!r})", ref is not None and ref.kind == "dmc" \
                and tuple(ref.args) == (inner.domain, inner.task)
        else:
            env_id = env.spec.id if env.spec is not None else type(inner).__name__
            found, same = f"gym('{env_id}')", ref is not None and ref.kind == "gym" and ref.args[0] == env_id
        if not same:
            wanted = f"{ref.kind}({', '.join(map(repr, ref.args))})" if ref else "no env"
            raise SpecError([error(E_ENV_MISMATCH, f"the spec is written for {wanted}, not {found}",
                                   ref.span if ref else ast.Span.unknown(self.reward_spec.path))])

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._bound.observe_reset(obs)
        return obs, info

    def step(self, action):
        self._bound.check(action)  # the spec's analysis assumes actions within the action space
        obs, env_reward, terminated, truncated, info = self.env.step(action)
        signals = self._bound.observe(action, obs, info)
        stored = np.array(self.compiled.store(signals))  # every array in `info` is this step's own copy
        psi = np.array(self.compiled.nominal_psi)
        terms = {k: np.array(v) for k, v in self.compiled.term_values(signals).items()}
        info = dict(info, env_reward=env_reward, stored=stored, psi=psi, reward_terms=terms)
        if self._members is not None:
            info["family_rewards"] = self.compiled.reward_np(self._members, stored)
        if self.reward_terms:
            reward = self.reward_signs * np.array([np.sum(terms[t]) for t in self.reward_terms], dtype=np.float32)
        else:
            reward = float(self.compiled.reward_np(psi, stored))
        return obs, reward, terminated, truncated, info


class VectorRewardView(RewardSpecWrapper):
    """`RewardSpecWrapper(..., vector_reward=True)`: the MO-Gymnasium style reward vector."""

    def __init__(self, env: gymnasium.Env, spec: Spec | str | Path, family: str | None = None, seed: int = 0):
        gymnasium.utils.RecordConstructorArgs.__init__(self, spec=spec, family=family, seed=seed,
                                                       _disable_deepcopy=True)
        super().__init__(env, spec, family=family, seed=seed, vector_reward=True)


class DmControlEnv(gymnasium.Env):
    """A dm_control suite task as a gymnasium env (see the module docstring)."""

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, domain: str, task: str, render_mode: str | None = None, width: int = 480,
                 height: int = 480, camera_id: int = 0):
        from rewardlang.bindings import gl
        from rewardlang.bindings.dmc import DmcEnv, check_ref

        check_ref((domain, task), ast.Span.unknown())
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode {render_mode!r}: this env renders 'rgb_array' frames only")
        if render_mode is not None:
            gl.select()  # an offscreen OpenGL backend, before the task's physics loads
        self.domain, self.task, self.render_mode = domain, task, render_mode
        self.size, self.camera_id = (height, width), camera_id
        self.bound = DmcEnv(domain, task, seed=0)  # a spec's wrapper attaches its signals to it
        spec = self.bound.raw.action_spec()  # float64 bounds, as dm_control's (quadruped's 0.8 is no float32)
        low, high = (np.broadcast_to(b, spec.shape).astype(np.float64) for b in (spec.minimum, spec.maximum))
        self.action_space = gymnasium.spaces.Box(low, high, dtype=np.float64)
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, self.bound.reset(0).shape, np.float64)
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self.bound.raw.control_timestep())}
        self.last_signals: dict = {}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        obs = self.bound.reset(int(self.np_random.integers(2**31)))  # the task's start drawn from np_random
        return obs.copy(), {}

    def step(self, action):
        step = self.bound.step(np.asarray(action, np.float64))
        self.last_signals = step.signals
        return step.obs.copy(), step.reward, step.terminated, step.truncated, {}

    def render(self):
        if self.render_mode == "rgb_array":
            return self.bound.raw.physics.render(*self.size, camera_id=self.camera_id)
        return None

    def close(self):
        self.bound.raw.close()


class _DmControlSignals:
    """A spec's signals on a `DmControlEnv`: read by its own step, right after the physics step."""

    def __init__(self, env: DmControlEnv, signals: dict):
        env.bound.attach(signals)
        self.env = env

    def check(self, action) -> None:  # the env's step refuses actions outside the bounds itself
        pass

    def observe_reset(self, obs) -> None:
        pass

    def observe(self, action, obs, info) -> dict:
        return self.env.last_signals


gymnasium.register("rewardlang/DmControl-v0", entry_point=DmControlEnv)


def make(spec: Spec | str | Path, family: str | None = None, seed: int = 0, vector_reward: bool = False,
         render_mode: str | None = None) -> RewardSpecWrapper:
    """The spec's env (gymnasium's, or a dm_control task as `DmControlEnv`) with the spec's reward."""
    import rewardlang

    from rewardlang.bindings import bind

    loaded = rewardlang.load(spec) if isinstance(spec, (str, Path)) else spec
    ref = bind(loaded.env, loaded.path) and loaded.env  # a spec without an env: the binding's own E101
    env = gymnasium.make("rewardlang/DmControl-v0", domain=ref.args[0], task=ref.args[1], render_mode=render_mode) \
        if ref.kind == "dmc" else gymnasium.make(ref.args[0], render_mode=render_mode)
    return RewardSpecWrapper(env, loaded, family=family, seed=seed, vector_reward=vector_reward)


def linear_terms(spec: Spec) -> list[tuple[str, float]]:
    """(term, weight) of the nominal reward `sum(w * t, ...)`; SpecError if it is not that shape."""
    reward = spec.rewards[spec.nominal.reward]
    expr = reward.expr
    if not (isinstance(expr, ast.Call) and isinstance(expr.func, ast.Name) and expr.func.id == "sum"
            and len(expr.args) > 1):
        raise SpecError([error(E_NOT_LINEAR, f"reward '{reward.name}' is not a sum of weighted terms",
                               reward.span, "a vector reward needs `sum(w1 * t1, w2 * t2, ...)`")])
    return [_weighted_term(arg, spec, reward.span) for arg in expr.args]


def _weighted_term(arg: ast.Expr, spec: Spec, span: ast.Span) -> tuple[str, float]:
    sign = 1.0
    if isinstance(arg, ast.UnaryOp) and arg.op == "-":
        sign, arg = -1.0, arg.operand
    if isinstance(arg, ast.Name) and arg.id in spec.terms:
        return arg.id, sign
    if isinstance(arg, ast.BinOp) and arg.op == "*":
        for w, t in ((arg.left, arg.right), (arg.right, arg.left)):
            weight = _number(w)
            if weight is not None and isinstance(t, ast.Name) and t.id in spec.terms:
                return t.id, sign * weight
    raise SpecError([error(E_NOT_LINEAR, "not a weighted term (`w * term`)", getattr(arg, "span", span))])


def _number(expr: ast.Expr) -> float | None:
    if isinstance(expr, ast.Number):
        return expr.value
    if isinstance(expr, ast.UnaryOp) and expr.op == "-" and isinstance(expr.operand, ast.Number):
        return -expr.operand.value
    return None
