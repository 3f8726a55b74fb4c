"""What every env binding shares: the `Step` record, the `Binding` and `BoundEnv` skeletons.

A `Binding` is the static view of one env (shapes, bounds, which sources exist), answered by a
single probe instance loaded once. A `BoundEnv` is one live env plus the compiled getters of a
spec's signals; its `step` runs exactly one underlying env step (no action repeat, no rescaling)
and reads every signal right after it, which is what keeps counterfactual rewards exact.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rewardlang import ast
from rewardlang.bindings.sources import Compiled, Getter, compile_source


@dataclass
class Step:
    obs: np.ndarray
    reward: float  # the env's own reward for this env step
    terminated: bool
    truncated: bool
    signals: dict[str, np.ndarray]


def check_action(action: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """`action` if it lies within the action bounds; the checker relies on that (and a reward that
    reads the action must see what the env was given), so an action outside is an error."""
    if not (np.all(action >= low) and np.all(action <= high)):
        raise ValueError(f"action {np.array2string(np.asarray(action), precision=4)} is outside the action "
                         f"bounds [{np.array2string(low, precision=4)}, {np.array2string(high, precision=4)}]")
    return action


class BoundEnv:
    """One live env. Subclasses implement `reset`, `step` and `resolve` (one source -> getter)."""

    raw: object

    def __init__(self) -> None:
        self._getters: tuple[tuple[str, Getter], ...] = ()

    def attach(self, signals: dict[str, ast.Expr]) -> "BoundEnv":
        """Compile the spec's signals against this env (raises SpecError on a bad source)."""
        self._getters = tuple((name, compile_source(expr, self.resolve).get) for name, expr in signals.items())
        return self

    def read_signals(self) -> dict[str, np.ndarray]:
        return {name: get() for name, get in self._getters}

    def resolve(self, expr: ast.Expr) -> Getter | None:
        raise NotImplementedError


class Binding:
    """The static facts of one env; `make` gives live envs with a spec's signals attached."""

    kind: str
    id: str
    obs_shape: tuple[int, ...] | None  # None: the observations have no flat form (a Dict space)
    action_shape: tuple[int, ...] | None
    action_low: np.ndarray  # per element of action_shape
    action_high: np.ndarray
    default_action_repeat: int
    episodic: bool  # episodes end when the env says so (terminated), not only at a time limit
    renders: bool  # frames of it can be rendered offscreen as pixel observations

    def __init__(self, probe: BoundEnv) -> None:
        self._probe = probe

    def source_shape(self, expr: ast.Expr) -> tuple[int, ...]:
        """The shape of a signal expression in this env; SpecError with the span if it is invalid."""
        return self.source(expr).shape

    def source(self, expr: ast.Expr) -> Compiled:
        """A signal expression compiled on the probe env: shape and the per-element range the env
        guarantees (the checker's facts); SpecError with the span if it is invalid."""
        return compile_source(expr, self._probe.resolve)

    def sample_action(self, rng: np.random.Generator):
        """A uniform random action (a bounded Box; gymnasium bindings sample any space)."""
        return rng.uniform(self.action_low, self.action_high)

    def make(self, signals: dict[str, ast.Expr], seed: int) -> BoundEnv:
        return self._new_env(seed).attach(signals)

    def _new_env(self, seed: int) -> BoundEnv:
        raise NotImplementedError
