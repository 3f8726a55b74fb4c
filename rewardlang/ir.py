"""The canonical JSON IR of a checked spec, and its content hash.

The IR is the spec as data: declarations in order, expressions as `[NodeType, field, ...]` lists
(spans left out), numbers as floats (non-finite ones as the strings "inf", "-inf", "nan"), keyword
arguments sorted by name. Two specs that differ only in whitespace, comments or spans have the
same IR and therefore the same hash; `decode_spec` turns an IR back into a `Spec`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from typing import Any

from rewardlang import ast, spec as S
from rewardlang.ast import Span

IR_VERSION = 1
_NONFINITE = {"inf": math.inf, "-inf": -math.inf, "nan": math.nan}


def number(x: float) -> float | str:
    x = float(x)
    if math.isfinite(x):
        return x
    return "nan" if math.isnan(x) else ("inf" if x > 0 else "-inf")


def unnumber(x: float | str) -> float:
    return _NONFINITE[x] if isinstance(x, str) else float(x)


def encode_expr(node: Any) -> Any:
    """An AST node (or field value) as canonical JSON data."""
    if node is None or isinstance(node, (bool, str)):
        return node
    if isinstance(node, (int, float)):
        return number(node)
    if isinstance(node, tuple):
        items = [encode_expr(x) for x in node]
        if node and all(isinstance(x, ast.Keyword) for x in node):
            items.sort(key=lambda kw: kw[1])
        return items
    if isinstance(node, ast.UnaryOp) and node.op == "+":
        return encode_expr(node.operand)
    fields = [f.name for f in dataclasses.fields(node) if f.name != "span"]
    return [type(node).__name__] + [encode_expr(getattr(node, f)) for f in fields]


def decode_expr(data: Any, span: Span) -> Any:
    """The inverse of `encode_expr`; every node gets `span`."""
    if data is None or isinstance(data, (bool, str)):
        return data
    if isinstance(data, (int, float)):
        return float(data)
    if data and isinstance(data[0], str) and hasattr(ast, data[0]):
        cls = getattr(ast, data[0])
        names = [f.name for f in dataclasses.fields(cls) if f.name != "span"]
        values = {n: decode_expr(v, span) for n, v in zip(names, data[1:])}
        if cls is ast.Number:
            values["value"] = unnumber(data[1])
        return cls(**values, span=span)
    return tuple(decode_expr(x, span) for x in data)


def _instance(inst: S.RewardInstance) -> dict:
    return {"reward": inst.reward, "args": [[k, number(v)] for k, v in inst.args]}


def _family(kind: S.FamilyKind) -> dict:
    if isinstance(kind, S.PerturbFamily):
        return {"kind": "perturb", "reward": kind.reward, "dist": kind.dist,
                "low": number(kind.low), "high": number(kind.high), "sigma": number(kind.sigma),
                "stratified": kind.stratified, "size": kind.size}
    if isinstance(kind, S.GridFamily):
        return {"kind": "grid", "reward": kind.reward,
                "axes": [[n, [number(v) for v in vals]] for n, vals in kind.axes]}
    if isinstance(kind, S.SetFamily):
        return {"kind": "set", "members": [_instance(m) for m in kind.members]}
    return {"kind": "sample", "reward": kind.reward,
            "axes": [[n, d.kind, [number(a) for a in d.args]] for n, d in kind.axes]}


def encode_spec(spec: S.Spec, seed: int) -> dict:
    """The canonical IR of `spec` compiled with `seed` (finite families depend on it)."""
    env = None if spec.env is None else {"kind": spec.env.kind, "args": list(spec.env.args)}
    return {
        "version": IR_VERSION,
        "seed": int(seed),
        "env": env,
        "signals": [{"name": s.name, "expr": encode_expr(s.expr),
                     "shape": None if s.shape is None else list(s.shape)}
                    for s in spec.signals.values()],
        "terms": [{"name": t.name, "expr": encode_expr(t.expr),
                   "shape": None if t.shape is None else list(t.shape),
                   "interval": [number(x) for x in t.interval]} for t in spec.terms.values()],
        "params": [{"name": p.name, "nominal": number(p.nominal), "low": number(p.low),
                    "high": number(p.high)} for p in spec.params.values()],
        "rewards": [{"name": r.name, "expr": encode_expr(r.expr),
                     "interval": [number(x) for x in r.interval],
                     "params": [{"name": q.name, "low": number(q.low), "high": number(q.high),
                                 "default": None if q.default is None else number(q.default)}
                                for q in r.params]} for r in spec.rewards.values()],
        "nominal": _instance(spec.nominal),
        "families": [{"name": f.name, **_family(f.kind)} for f in spec.families.values()],
    }


def canonical_json(ir: dict) -> str:
    return json.dumps(ir, sort_keys=True, separators=(",", ":"), allow_nan=False)


def content_hash(ir: dict) -> str:
    return hashlib.sha256(canonical_json(ir).encode()).hexdigest()


def declaration_spans(spec: S.Spec) -> dict[str, list]:
    """Spans of every declaration, kept beside the IR so diagnostics survive a round trip."""
    out = {}
    groups = {"env": [spec.env] if spec.env else [], "signal": spec.signals.values(),
              "term": spec.terms.values(), "param": spec.params.values(),
              "reward": spec.rewards.values(), "family": spec.families.values()}
    for kind, decls in groups.items():
        for d in decls:
            s = d.span
            out[f"{kind}:{getattr(d, 'name', '')}"] = [s.file, s.line, s.col, s.end_line,
                                                       s.end_col, s.start, s.end]
    n = spec.nominal.span
    out["nominal:"] = [n.file, n.line, n.col, n.end_line, n.end_col, n.start, n.end]
    return out


def _decode_instance(d: dict, span: Span) -> S.RewardInstance:
    return S.RewardInstance(d["reward"], tuple((k, unnumber(v)) for k, v in d["args"]), span)


def _decode_family(d: dict, span: Span) -> S.FamilyKind:
    if d["kind"] == "perturb":
        return S.PerturbFamily(d["reward"], d["dist"], unnumber(d["low"]), unnumber(d["high"]),
                               unnumber(d["sigma"]), d["stratified"], d["size"])
    if d["kind"] == "grid":
        return S.GridFamily(d["reward"], tuple((n, tuple(unnumber(v) for v in vals))
                                               for n, vals in d["axes"]))
    if d["kind"] == "set":
        return S.SetFamily(tuple(_decode_instance(m, span) for m in d["members"]))
    return S.SampleFamily(d["reward"], tuple(
        (n, S.Distribution(k, tuple(unnumber(a) for a in args))) for n, k, args in d["axes"]))


def decode_spec(ir: dict, source: str, path: str, spans: dict[str, list]) -> S.Spec:
    """Rebuild the `Spec` an IR was encoded from; spans come from `declaration_spans`."""
    def span(key: str) -> Span:
        return Span(*spans[key]) if key in spans else Span.unknown(path)

    def interval(xs):
        return (unnumber(xs[0]), unnumber(xs[1]))

    env = None
    if ir["env"] is not None:
        env = S.EnvRef(ir["env"]["kind"], tuple(ir["env"]["args"]), span("env:"))
    signals = {}
    for d in ir["signals"]:
        sp = span(f"signal:{d['name']}")
        shape = None if d["shape"] is None else tuple(d["shape"])
        signals[d["name"]] = S.SignalDef(d["name"], decode_expr(d["expr"], sp), shape, sp)
    terms = {}
    for d in ir["terms"]:
        sp = span(f"term:{d['name']}")
        terms[d["name"]] = S.TermDef(d["name"], decode_expr(d["expr"], sp), tuple(d["shape"]),
                                     interval(d["interval"]), sp)
    params = {d["name"]: S.ParamDef(d["name"], unnumber(d["nominal"]), unnumber(d["low"]),
                                    unnumber(d["high"]), span(f"param:{d['name']}"))
              for d in ir["params"]}
    rewards = {}
    for d in ir["rewards"]:
        sp = span(f"reward:{d['name']}")
        rparams = tuple(S.RewardParamDef(q["name"], unnumber(q["low"]), unnumber(q["high"]),
                                         None if q["default"] is None else unnumber(q["default"]),
                                         sp) for q in d["params"])
        rewards[d["name"]] = S.RewardDef(d["name"], rparams, decode_expr(d["expr"], sp),
                                         interval(d["interval"]), sp)
    families = {}
    for d in ir["families"]:
        sp = span(f"family:{d['name']}")
        families[d["name"]] = S.FamilyDef(d["name"], _decode_family(d, sp), sp)
    return S.Spec(path=path, source=source, env=env, signals=signals, terms=terms, params=params,
                  rewards=rewards, nominal=_decode_instance(ir["nominal"], span("nominal:")),
                  families=families)
