"""`compile(spec) -> CompiledSpec`: pure data plus pure functions, the trainer's whole view of a spec.

    compiled = rewardlang.compile(spec, seed=0)
    stored = compiled.store(step.signals)             # NumPy, at collection time: (..., k)
    r = compiled.reward(psi, stored)                  # JAX, in the update: (..., p), (..., k) -> (...)
    psi, cond = compiled.family("prc").sample(key, n)

`compile -o DIR` writes the artifact that `load_artifact(DIR)` turns back into a CompiledSpec.
Everything here that walks a spec's trees runs through `rewardlang.deep` (long chains of terms
inline into deep trees).
"""

from __future__ import annotations

import dataclasses
import json
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping

import numpy as np

from rewardlang import deep
from rewardlang.files import read_text
from rewardlang import ir as IR
from rewardlang import spec as S
from rewardlang.analysis import (Analysis, PsiSlot, StoredLayout, analyze, combination,
                                 lower_nominal, nominal_lowerer, split_coefficient)
from rewardlang.codegen import jax as jax_codegen
from rewardlang.codegen import numpy as np_codegen
from rewardlang.codegen.lower import render
from rewardlang.diagnostics import Diagnostic, SpecError, error, warning
from rewardlang.families import Family, build_family

ARTIFACT_SUFFIX = ".ir.json"


@dataclass(eq=False)
class CompiledSpec:
    """A compiled spec. One global psi layout serves every reward and family of the spec.

    psi (p floats): slot 0 selects the reward (index into `analysis.rewards`), then each
    compiled reward's varied parameters and, if perturbed, its coefficient slots (weights of a
    top-level `sum` or exponents of a `prod`, nominal values with their signs), then the varied
    global params; `psi_slots` labels them. `stored` (k floats per env step) holds the maximal
    psi-free sub-expressions over signals, each labelled, vectors flattened.
    """

    spec: S.Spec
    ir: dict
    hash: str
    seed: int
    signals: tuple[tuple[str, tuple[int, ...]], ...]
    stored: StoredLayout
    psi_slots: tuple[PsiSlot, ...]
    nominal_psi: np.ndarray  # (p,) float32
    warnings: tuple[Diagnostic, ...]
    analysis: Analysis = field(repr=False)
    _reward: object = field(repr=False)
    _reward_np: object = field(repr=False)
    _store: object = field(repr=False)
    _terms: object = field(repr=False)
    _contributions: tuple = field(repr=False)
    _families: dict = field(repr=False)
    _specialized: dict = field(default_factory=dict, repr=False)

    @property
    def psi_size(self) -> int:
        return len(self.psi_slots)

    @property
    def families(self) -> tuple[str, ...]:
        return tuple(self.spec.families)

    def store(self, signals: Mapping[str, np.ndarray]) -> np.ndarray:
        """What the replay keeps per env step: signals with common leading dims -> (..., k)."""
        return self._store(signals)

    def reward(self, psi, stored):
        """Pure JAX: psi (..., p), stored (..., k) -> (...) float32; jit- and vmap-able."""
        return self._reward(psi, stored)

    def reward_for(self, rewards) -> Callable:
        """`reward` evaluating only the named rewards' branches: the same values for any psi
        that selects one of them (e.g. `family.rewards`), less work when the spec has others."""
        key = tuple(r for r in self.analysis.rewards if r in set(rewards))
        if key not in self._specialized:
            branches = [(i, self.analysis.branches[i]) for i, r in enumerate(self.analysis.rewards)
                        if r in key]
            self._specialized[key] = deep.run(
                jax_codegen.reward_function, branches, 0,
                [(s.offset, s.shape) for s in self.stored.slots],
                lambda s: tuple(self.spec.signals[s].shape or ()))
        return self._specialized[key]

    def reward_np(self, psi, stored) -> np.ndarray:
        """The NumPy twin of `reward`, in float64."""
        return self._reward_np(psi, stored)

    def term_values(self, signals: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Every term under nominal params (global params as the nominal instance binds them)."""
        return dict(zip(self.spec.terms, self._terms(signals))) if self.spec.terms else {}

    def nominal_contributions(self, signals) -> dict[str, np.ndarray]:
        """Top-level sum: w_i * t_i per term; prod: t_i ** e_i; any other reward: {}."""
        labels, fn = self._contributions
        return dict(zip(labels, fn(signals))) if labels else {}

    def family(self, name: str, seed: int | None = None, spread: float | None = None) -> Family:
        """A family's sampler; `seed` redraws finite sets, `spread` s sets loguniform(1/s, s)."""
        if seed is None and spread is None:
            return self._families[name]
        fam = self.spec.families[name]
        if spread is not None and isinstance(fam.kind, S.PerturbFamily):
            fam = S.FamilyDef(fam.name, _with_spread(fam.kind, spread), fam.span)
        return deep.run(build_family, fam, self.analysis, self.nominal_psi.astype(np.float64),
                        self.seed if seed is None else seed)

    def psi_of(self, instance: S.RewardInstance) -> np.ndarray:
        """The psi (p,) float32 of a reward instance, e.g. for finetuning or evaluation."""
        return self.analysis.psi_of(instance).astype(np.float32)

    def with_nominal(self, reward: str, path: str = "<reward>") -> "CompiledSpec":
        """This compiled spec with `reward` (e.g. "stand_at(h=0.5)") as its nominal, for
        finetuning on a target reward: parsed as one reward instance (diagnostics point into
        `reward`, named `path`), checked against the spec, expressible in this psi layout (E701
        otherwise). The psi and stored layouts and the reward functions are unchanged; the nominal
        psi, the families' nominal rows, the term values and the per-term contributions are the
        target's. The IR and hash are those of the spec with the new nominal."""
        try:
            return deep.run(self._with_nominal, reward, path)
        except SpecError as err:  # E701 points into `reward` too
            raise SpecError(err.diagnostics, err.source or reward) from None

    def _with_nominal(self, reward: str, path: str) -> "CompiledSpec":
        from rewardlang.loader import reward_instance

        inst = reward_instance(self.spec, reward, path)
        spec = dataclasses.replace(self.spec, nominal=inst)
        nominal = self.analysis.psi_of(inst)
        shape_of = _shape_of(spec)
        ir = IR.encode_spec(spec, self.seed)
        return dataclasses.replace(
            self, spec=spec, ir=ir, hash=IR.content_hash(ir), nominal_psi=nominal.astype(np.float32),
            _terms=_terms(spec, shape_of), _contributions=_contributions(spec, shape_of),
            _families={name: build_family(fam, self.analysis, nominal, self.seed)
                       for name, fam in spec.families.items()})


def _with_spread(kind: S.PerturbFamily, spread: float) -> S.PerturbFamily:
    return S.PerturbFamily(kind.reward, "loguniform", 1.0 / spread, float(spread), kind.sigma,
                           kind.stratified, kind.size)


def compile(spec: S.Spec, seed: int = 0) -> CompiledSpec:  # noqa: A001 - the language's verb
    """Analyse psi-dependence, generate the NumPy/JAX functions and build every family."""
    return deep.run(_compile, spec, seed)


def _compile(spec: S.Spec, seed: int) -> CompiledSpec:
    try:
        return _build(spec, seed)
    except RecursionError:
        raise SpecError([error("E004", "the spec's expressions are nested too deeply to compile",
                               spec.nominal.span)], spec.source) from None


def _build(spec: S.Spec, seed: int) -> CompiledSpec:
    an = analyze(spec)
    shape_of = _shape_of(spec)
    nodes = [slot.node for slot in an.stored.slots]
    slots = [(slot.offset, slot.shape) for slot in an.stored.slots]
    nominal = an.psi_of(spec.nominal)
    families = {name: build_family(fam, an, nominal, seed) for name, fam in spec.families.items()}
    ir = IR.encode_spec(spec, seed)
    return CompiledSpec(
        spec=spec, ir=ir, hash=IR.content_hash(ir), seed=seed,
        signals=tuple((s.name, tuple(s.shape) if s.shape is not None else None)
                      for s in spec.signals.values()),
        stored=an.stored, psi_slots=an.psi_slots, nominal_psi=nominal.astype(np.float32),
        warnings=tuple(_duplicate_members(an, families, spec)), analysis=an,
        _reward=jax_codegen.reward_function(list(enumerate(an.branches)), 0, slots, shape_of),
        _reward_np=np_codegen.reward_function(list(enumerate(an.branches)), 0, slots, shape_of),
        _store=np_codegen.store_function(nodes, shape_of),
        _terms=_terms(spec, shape_of),
        _contributions=_contributions(spec, shape_of),
        _families=families,
    )


def _shape_of(spec: S.Spec) -> Callable[[str], tuple]:
    return lambda s: tuple(spec.signals[s].shape or ())


def _terms(spec: S.Spec, shape_of):
    """Every term's values with params as the nominal instance binds them (None: no terms)."""
    lowerer = nominal_lowerer(spec, None, dict(spec.nominal.args))
    nodes = [lowerer.term(t) for t in spec.terms]
    return np_codegen.values_function(nodes, shape_of) if nodes else None


def _contributions(spec: S.Spec, shape_of):
    inst = spec.nominal
    tree = lower_nominal(spec, spec.rewards[inst.reward].expr, inst.reward, dict(inst.args))
    combo = combination(tree)
    if combo is None:
        return (), None
    combiner, args = combo
    names = {("sig", s): s for s in spec.signals}
    terms = nominal_lowerer(spec, None, dict(inst.args))
    names |= {terms.term(t): t for t in reversed(spec.terms)}
    labels, seen = [], Counter()
    for arg in args:
        label = render(split_coefficient(arg, combiner)[1], names.get)
        labels.append(label + "'" * seen[label])
        seen[label] += 1
    return tuple(labels), np_codegen.values_function(list(args), shape_of)


def _duplicate_members(an: Analysis, families: dict[str, Family], spec: S.Spec):
    """Warn for finite-family members that compute the same reward (same values in the slots
    their reward reads) as an earlier member: one warning per family, naming the first pair and
    how many repeat. Per reward, one sort of its members' read slots (`np.unique`), not a
    comparison per member."""
    for name, fam in families.items():
        if fam.members is None or isinstance(spec.families[name].kind, S.SetFamily):  # `check` warns of sets
            continue
        rows = np.asarray(fam.members[1:], np.float64)
        first = np.arange(len(rows))  # each member's first equal member (itself if none came before)
        for r in np.unique(rows[:, 0]).astype(int):
            mine = np.flatnonzero(rows[:, 0] == r)
            _, where, which = np.unique(rows[np.ix_(mine, an.reads(an.rewards[r]))], axis=0, return_index=True,
                                        return_inverse=True)
            first[mine] = mine[where[which.ravel()]]
        repeats = np.flatnonzero(first != np.arange(len(rows)))
        if len(repeats):
            a, b = int(first[repeats[0]]) + 1, int(repeats[0]) + 1
            more = f" ({len(repeats)} members repeat an earlier one)" if len(repeats) > 1 else ""
            yield warning("W701", f"members {a} ({fam.labels[a]}) and {b} ({fam.labels[b]}) of family '{name}' "
                          f"are the same reward{more}", spec.families[name].span,
                          "drop one, or vary a parameter the reward actually reads")


# --- artifact -------------------------------------------------------------------------------


def artifact_name(spec: S.Spec) -> str:
    return Path(spec.path).name.removesuffix(".rew") or "spec"


def write_artifact(compiled: CompiledSpec, out: Path) -> Path:
    """DIR/<name>.ir.json (IR, hash, source, spans) and DIR/<name>.sha256; returns the IR path."""
    return deep.run(_write_artifact, compiled, Path(out))


def _write_artifact(compiled: CompiledSpec, out: Path) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    name = artifact_name(compiled.spec)
    doc = {"hash": compiled.hash, "ir": compiled.ir, "path": compiled.spec.path,
           "source": compiled.spec.source, "spans": IR.declaration_spans(compiled.spec)}
    path = out / f"{name}{ARTIFACT_SUFFIX}"
    path.write_text(_document(doc))
    (out / f"{name}.sha256").write_text(f"{compiled.hash}  {path.name}\n")
    return path


def _document(doc: dict) -> str:
    """One top-level key per line, each value as compact JSON: an indented dump would cost time
    quadratic in the depth of the IR (it re-yields every line through every level above it)."""
    lines = [f" {json.dumps(k)}: {json.dumps(v, sort_keys=True, allow_nan=False)}"
             for k, v in sorted(doc.items())]
    return "{\n" + ",\n".join(lines) + "\n}\n"


def _reparsed(doc: dict) -> S.Spec | None:
    """The artifact's source checked again, if it still yields the same IR: every expression
    keeps its exact span. Otherwise (env library missing, another frontend version) None, and the
    IR itself is decoded, with declaration-level spans."""
    from rewardlang.loader import loads

    try:
        spec = loads(doc["source"], doc["path"])
    except SpecError:
        return None
    return spec if IR.content_hash(IR.encode_spec(spec, doc["ir"]["seed"])) == doc["hash"] else None


def load_artifact(directory: str | Path) -> CompiledSpec:
    """Rebuild the CompiledSpec from an artifact directory written by `compile -o DIR`."""
    return deep.run(_load_artifact, directory)


def _load_artifact(directory: str | Path) -> CompiledSpec:
    directory = Path(directory)
    paths = sorted(directory.glob(f"*{ARTIFACT_SUFFIX}")) if directory.is_dir() else [directory]
    if len(paths) != 1:
        raise FileNotFoundError(f"expected exactly one *{ARTIFACT_SUFFIX} in {directory}, "
                                f"found {len(paths)}")
    doc = json.loads(read_text(paths[0]))
    spec = _reparsed(doc) or IR.decode_spec(doc["ir"], doc["source"], doc["path"], doc["spans"])
    compiled = compile(spec, seed=doc["ir"]["seed"])
    if compiled.hash != doc["hash"]:
        raise SpecError([error("E703", f"artifact {paths[0]} does not match its hash (it was "
                               "edited, or written by another IR version)", spec.nominal.span)])
    return compiled
