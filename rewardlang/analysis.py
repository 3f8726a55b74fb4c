"""psi-dependency analysis: one global psi layout per spec, and the stored layout it implies.

psi (float32, length p) has, in order: slot 0, the reward selector (index into the rewards any
family or the nominal uses, in declaration order); per such reward, its parameters that take more
than one value across those uses, then, if some family perturbs it, one coefficient slot per term
of its top-level `sum` (the weight, sign included) or `prod` (the exponent); last, the global
params some family varies. Everything else is folded to a constant. `stored` is then exactly the
maximal sub-expressions over signals with no psi slot in them, deduplicated across rewards.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np

from rewardlang import ast, spec as S
from rewardlang.codegen.lower import CONSTANTS, Shapes, call_parts, contains, lower, num, render
from rewardlang.codegen.nodes import LEAVES, children, left, meta, operand, rebuild, right, tag
from rewardlang.codegen.emit import NONNEGATIVE_POWER
from rewardlang.codegen.numpy import evaluate_constant
from rewardlang.diagnostics import SpecError, error

VARIES = object()  # a value drawn from a continuous distribution


class Node(tuple):
    """A lowered inner node whose hash is computed once, from its children's cached hashes.

    Inlined chains of terms make trees as deep as the chain is long, and every memo of the
    analysis and the code generator is keyed by nodes: with plain tuples each lookup would hash
    the whole sub-tree. `intern` builds these bottom-up and shares equal sub-trees (one object),
    so hashing and comparing a node costs its arity. They compare and hash like plain tuples.
    """

    def __new__(cls, items):
        node = super().__new__(cls, items)
        node._hash = tuple.__hash__(node)
        return node

    def __hash__(self) -> int:
        return self._hash


def intern(node: tuple, table: dict) -> tuple:
    """`node` with every inner sub-tree a shared `Node` (leaves stay plain tuples)."""
    if type(node) is Node or tag(node) in LEAVES:
        return node
    kids = [intern(c, table) if isinstance(c, tuple) else c for c in children(node)]
    made = Node(rebuild(node, kids))
    return table.setdefault(made, made)


@dataclass(frozen=True)
class PsiSlot:
    index: int
    label: str  # "selector", "stand_at.h", "hop.w[standing]", "k_ctrl"
    kind: str  # "selector" | "reward_param" | "coefficient" | "param"
    reward: str | None = None
    name: str | None = None  # parameter name, or the term a coefficient weighs


@dataclass(frozen=True)
class StoredSlot:
    label: str
    shape: tuple[int, ...]
    offset: int
    node: tuple = field(repr=False)

    @property
    def size(self) -> int:
        return math.prod(self.shape)

    @property
    def slice(self) -> slice:
        return slice(self.offset, self.offset + self.size)


@dataclass(frozen=True)
class StoredLayout:
    """What the replay keeps per env step: `size` floats, the labelled slots flattened in order."""

    slots: tuple[StoredSlot, ...]

    @property
    def size(self) -> int:
        return sum(s.size for s in self.slots)

    def __getitem__(self, label: str) -> StoredSlot:
        for slot in self.slots:
            if slot.label == label:
                return slot
        raise KeyError(label)


@dataclass
class Analysis:
    spec: S.Spec
    rewards: tuple[str, ...]  # selector value i -> reward name
    psi_slots: tuple[PsiSlot, ...]
    branches: tuple[tuple, ...]  # per reward, a lowered tree over psi / stored leaves
    stored: StoredLayout
    folded: dict[tuple[str | None, str], float]  # (reward or None, param) -> constant value
    coefficients: dict[str, tuple[tuple[int, float], ...]]  # reward -> (slot, nominal value)
    names: dict[tuple, str]  # lowered sub-trees that are signals or terms -> their name

    @property
    def psi_size(self) -> int:
        return len(self.psi_slots)

    @functools.cached_property
    def _coefficient_values(self) -> dict[int, float]:
        return {i: v for coefs in self.coefficients.values() for i, v in coefs}

    def reads(self, reward: str) -> tuple[int, ...]:
        """The psi slots the reward's branch reads, selector included."""
        read = psi_read(self.branches[self.rewards.index(reward)])
        return (0,) + tuple(s.index for s in self.psi_slots if s.index in read)

    def psi_of(self, inst: S.RewardInstance, fill_missing: bool = False) -> np.ndarray:
        """The psi vector of a bound reward instance (unbound global params at nominal)."""
        if inst.reward not in self.rewards:
            raise SpecError([error("E701", f"reward '{inst.reward}' is not compiled into this "
                                   "spec's psi layout (use it in a family or as nominal)",
                                   inst.span)])
        args = dict(inst.args)
        rdef = self.spec.rewards[inst.reward]
        psi = np.zeros(self.psi_size)
        psi[0] = self.rewards.index(inst.reward)
        for slot in self.psi_slots[1:]:
            psi[slot.index] = self._slot_value(slot, inst.reward, rdef, args, fill_missing)
        for (owner, name), value in self.folded.items():
            given = args.get(name) if owner in (None, inst.reward) else None
            if given is not None and given != value:
                raise SpecError([error("E701", f"'{name}' is fixed to {value:g} in this compiled "
                                       f"spec; {inst.reward}({name}={given:g}) needs a family "
                                       "that varies it", inst.span)])
        return psi

    def _slot_value(self, slot, reward, rdef, args, fill_missing) -> float:
        if slot.kind == "param":
            return args.get(slot.name, self.spec.params[slot.name].nominal)
        if slot.kind == "coefficient":
            return self._coefficient_values[slot.index]
        other = self.spec.rewards[slot.reward]
        q = next(q for q in other.params if q.name == slot.name)
        if slot.reward == reward and slot.name in args:
            return args[slot.name]
        bound = family_bindings(self.spec, slot.reward)
        if slot.reward == reward and slot.name in bound:
            return bound[slot.name]
        if q.default is not None:
            return q.default
        if slot.reward != reward or fill_missing:
            return 0.5 * (q.low + q.high)
        raise SpecError([error("E405", f"{reward} needs a value for '{slot.name}'", rdef.span)])


def psi_read(node: tuple) -> frozenset[int]:
    """The psi slots a lowered tree reads (each shared sub-tree visited once)."""
    found, seen, todo = set(), set(), [node]
    while todo:
        n = todo.pop()
        if id(n) in seen:
            continue
        seen.add(id(n))
        if tag(n) == "psi":
            found.add(meta(n))
        todo.extend(children(n))
    return frozenset(found)


def _uses(spec: S.Spec):
    """(reward, {param: value or VARIES}) for the nominal and every family's members."""
    uses = [(spec.nominal.reward, dict(spec.nominal.args))]
    perturbed = []
    for fam in spec.families.values():
        k = fam.kind
        if isinstance(k, S.PerturbFamily):
            uses.append((k.reward, family_bindings(spec, k.reward)))
            perturbed.append(k.reward)
        elif isinstance(k, S.GridFamily):
            for name, values in k.axes:
                uses += [(k.reward, {name: v}) for v in values]
        elif isinstance(k, S.SetFamily):
            uses += [(m.reward, dict(m.args)) for m in k.members]
        else:
            uses.append((k.reward, {name: VARIES for name, _ in k.axes}))
    return uses, perturbed


def family_bindings(spec: S.Spec, reward: str) -> dict:
    """The parameter values a family over `reward` leaves unbound take: the nominal's, when the
    nominal is that reward (as the checker binds them), else none (defaults apply)."""
    return dict(spec.nominal.args) if spec.nominal.reward == reward else {}


def _param_values(spec: S.Spec, uses) -> dict[tuple[str | None, str], list]:
    values: dict[tuple[str | None, str], list] = {}
    for reward, args in uses:
        for q in spec.rewards[reward].params:
            values.setdefault((reward, q.name), []).append(args.get(q.name, q.default))
        for g, p in spec.params.items():
            values.setdefault((None, g), []).append(args.get(g, p.nominal))
    return values


def _varies(vals: list) -> bool:
    return any(v is VARIES for v in vals) or len({v for v in vals if v is not None}) > 1


class _Lowerer:
    """Resolves names to lowered nodes under the spec's global psi layout."""

    def __init__(self, spec: S.Spec, slot_of: dict, folded: dict, scope: str | None = None):
        self.spec, self.slot_of, self.folded, self.scope = spec, slot_of, folded, scope
        self.terms: dict[str, tuple] = {}
        self.nodes: dict[tuple, tuple] = {}

    def expr(self, expr: ast.Expr) -> tuple:
        """An expression in the scope of reward `scope` (None: terms and globals only)."""
        return intern(lower(expr, lambda n: self.resolve(n, self.scope)), self.nodes)

    def term(self, name: str) -> tuple:
        if name not in self.terms:
            tree = lower(self.spec.terms[name].expr, lambda n: self.resolve(n, None))
            self.terms[name] = intern(tree, self.nodes)
        return self.terms[name]

    def resolve(self, name: ast.Name, reward: str | None) -> tuple:
        n, spec = name.id, self.spec
        if reward is not None and any(q.name == n for q in spec.rewards[reward].params):
            key = (reward, n)
        elif n in spec.terms:
            return self.term(n)
        elif n in spec.signals:
            return ("sig", n)
        elif n in spec.params:
            key = (None, n)
        elif n in CONSTANTS:
            return num(CONSTANTS[n])
        else:
            raise SpecError([error("E201", f"unknown name '{n}'", name.span)])
        if key in self.slot_of:
            return ("psi", self.slot_of[key])
        if self.folded.get(key) is None:
            raise SpecError([error("E405", f"'{n}' has no value here", name.span)])
        return num(self.folded[key])

    def reward(self, name: str) -> tuple:
        return intern(lower(self.spec.rewards[name].expr, lambda n: self.resolve(n, name)),
                      self.nodes)


def is_constant(node: tuple) -> bool:
    return not contains(node, "sig") and not contains(node, "psi")


def split_coefficient(arg: tuple, combiner: str) -> tuple[tuple, tuple]:
    """(coefficient, base) of one argument of a top-level `sum` (weight) or `prod` (exponent)."""
    if combiner == "prod":
        if tag(arg) == "bin" and meta(arg) == "^":
            return right(arg), left(arg)
        return num(1.0), arg
    if tag(arg) == "neg":
        coef, base = split_coefficient(operand(arg), combiner)
        return ("neg", None, coef), base
    if tag(arg) == "bin" and meta(arg) == "*":  # the factor without signals is the weight
        if not contains(left(arg), "sig"):
            return left(arg), right(arg)
        if not contains(right(arg), "sig"):
            return right(arg), left(arg)
    return num(1.0), arg


def combination(node: tuple) -> tuple[str, tuple] | None:
    """('sum' | 'prod', args) when the node is a top-level combination with coefficient slots."""
    if tag(node) == "call":
        fname, args, kwargs = call_parts(node)
        if fname in ("sum", "prod") and args and not kwargs:
            return fname, args
    return None


def fold(node: tuple) -> tuple:
    """A constant scalar sub-tree as one number; other nodes unchanged."""
    if tag(node) in ("num", "str", "tuple") or not is_constant(node):
        return node
    value = np.asarray(evaluate_constant(node))
    return num(float(value)) if value.ndim == 0 else node


def analyze(spec: S.Spec) -> Analysis:
    uses, perturbed = _uses(spec)
    values = _param_values(spec, uses)
    used = {r for r, _ in uses}
    rewards = tuple(r for r in spec.rewards if r in used)
    folded = {key: next((v for v in vals if v is not None), None)
              for key, vals in values.items() if not _varies(vals)}

    slots = [PsiSlot(0, "selector", "selector")]
    slot_of: dict[tuple[str | None, str], int] = {}
    lowerer = _Lowerer(spec, slot_of, folded)
    for r in rewards:
        for q in spec.rewards[r].params:
            if (r, q.name) not in folded:
                slot_of[(r, q.name)] = len(slots)
                slots.append(PsiSlot(len(slots), f"{r}.{q.name}", "reward_param", r, q.name))
    coef_start = {}
    for r in rewards:
        if r in perturbed:
            coef_start[r] = len(slots)
            slots += [None] * _count_terms(spec.rewards[r])  # filled by _perturbable
    for g in spec.params:
        if (None, g) not in folded:
            slot_of[(None, g)] = len(slots)
            slots.append(PsiSlot(len(slots), g, "param", None, g))

    branches, coefficients = [], {}
    for r in rewards:
        tree = lowerer.reward(r)
        if r in coef_start:
            tree, coefs = _perturbable(tree, coef_start[r], r, lowerer, slots)
            coefficients[r] = coefs
        branches.append(tree)

    names: dict[tuple, str] = {}
    for t in spec.terms:  # a term's name reads better than the signal it may alias
        names.setdefault(lowerer.term(t), t)
    for s in spec.signals:
        names.setdefault(("sig", s), s)
    branches, stored = _extract(branches, spec, names, rewards)
    return Analysis(spec, rewards, tuple(slots), tuple(branches), stored, folded, coefficients,
                    names)


def _count_terms(rdef: S.RewardDef) -> int:
    e = rdef.expr
    if (isinstance(e, ast.Call) and isinstance(e.func, ast.Name) and e.func.id in ("sum", "prod")
            and e.args and not e.kwargs):
        return len(e.args)
    raise SpecError([error("E602", f"perturb needs '{rdef.name}' to be a top-level sum(...) or "
                           "prod(...) with coefficient slots", rdef.span)])


def _perturbable(tree, start, reward, lowerer, slots):
    """Rewrite `sum(w_i * t_i)` to `sum(psi_i * t_i)` (`prod(t_i ^ psi_i)`), psi_i nominally w_i.

    Perturbed exponents apply to terms the checker proved nonnegative, so they use the
    nonnegative-base power.
    """
    combiner, args = combination(tree)
    new_args, coefs = [], []
    for i, arg in enumerate(args):
        coef, base = split_coefficient(arg, combiner)
        slot = ("psi", start + i)
        label = render(base, lambda n: _name_of(n, lowerer))
        kind = "w" if combiner == "sum" else "e"
        slots[start + i] = PsiSlot(start + i, f"{reward}.{kind}[{label}]", "coefficient", reward,
                                   label)
        if tag(coef) == "num":
            value, scaled = meta(coef), slot
        elif is_constant(coef):
            value, scaled = float(evaluate_constant(coef)), slot
        else:
            value, scaled = 1.0, ("bin", "*", slot, coef)
        coefs.append((start + i, value))
        new_args.append(("bin", "*", scaled, base) if combiner == "sum"
                        else ("bin", NONNEGATIVE_POWER, base, scaled))
    return rebuild(tree, new_args), tuple(coefs)


def _name_of(node: tuple, lowerer: _Lowerer) -> str | None:
    term = next((t for t, n in lowerer.terms.items() if n == node), None)
    return term or (meta(node) if tag(node) == "sig" else None)


def _extract(branches, spec: S.Spec, names: dict[tuple, str], rewards: tuple[str, ...]):
    """Replace maximal psi-free sub-trees over signals by stored slots (deduplicated)."""
    found: dict[tuple, int] = {}

    def visit(node: tuple) -> tuple:
        if tag(node) in ("num", "str"):
            return node
        if not contains(node, "psi") and tag(node) != "tuple":
            if not contains(node, "sig"):
                return fold(node)
            if node not in found:
                found[node] = len(found)
            return ("stored", found[node])
        return rebuild(node, (visit(c) for c in children(node)))

    new = [visit(b) for b in branches]
    whole = {b: r for b, r in zip(branches, rewards) if b in found}  # fully stored rewards
    shapes = Shapes(lambda s: _signal_shape(spec, s))
    slots, offset = [], 0
    for node in found:
        shape = shapes(node)
        label = whole.get(node) or render(node, names.get)
        slots.append(StoredSlot(label, shape, offset, node))
        offset += math.prod(shape)
    return new, StoredLayout(tuple(slots))


def _signal_shape(spec: S.Spec, name: str) -> tuple:
    sig = spec.signals[name]
    if sig.shape is None:
        raise SpecError([error("E702", f"the shape of signal '{name}' is unknown (its env could "
                               "not be loaded); compiling needs it", sig.span)])
    return tuple(sig.shape)


def nominal_lowerer(spec: S.Spec, reward: str | None, args: dict) -> "_Lowerer":
    """Lowers expressions with every parameter at its nominal (or given) value: no psi slots.
    One lowerer shares the lowered terms between all the expressions it lowers."""
    folded = {(None, g): args.get(g, p.nominal) for g, p in spec.params.items()}
    if reward is not None:
        folded |= {(reward, q.name): args.get(q.name, q.default)
                   for q in spec.rewards[reward].params}
    return _Lowerer(spec, {}, folded, reward)


def lower_nominal(spec: S.Spec, expr: ast.Expr, reward: str | None, args: dict) -> tuple:
    """An expression with every parameter at its nominal (or given) value: no psi slots."""
    return nominal_lowerer(spec, reward, args).expr(expr)
