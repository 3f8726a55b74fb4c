"""`rewardlang compile`: write the artifact and show what the trainer will see.

The summary lists signals with shapes, the stored layout (k floats per env step), the global psi
layout with nominal values, every family with its size and conditioning, and the proven ranges of
terms and rewards.
"""

from __future__ import annotations

import io
import json
import sys
from pathlib import Path

from rewardlang import ir as IR
from rewardlang.commands import errors_as_json, unreadable
from rewardlang.compiler import CompiledSpec, compile, write_artifact
from rewardlang.diagnostics import SpecError, print_diagnostics


def _shape(shape) -> str:
    return "?" if shape is None else ("scalar" if shape == () else "x".join(map(str, shape)))


def _range(iv) -> str:
    return f"[{iv[0]:g}, {iv[1]:g}]"


def summary(c: CompiledSpec) -> dict:
    """The compiled spec as plain JSON data."""
    spec = c.spec
    fams = []
    for name in c.families:
        f = c.family(name)
        fams.append({"name": name, "kind": f.kind, "size": f.size, "cond_dim": f.cond_dim,
                     "varies": [c.psi_slots[s].label for s in f.slots]})
    return {
        "ok": True, "spec": spec.path, "hash": c.hash, "seed": c.seed,
        "env": None if spec.env is None else f"{spec.env.kind}({', '.join(spec.env.args)})",
        "nominal": c.ir["nominal"],
        "signals": [{"name": n, "shape": None if s is None else list(s)} for n, s in c.signals],
        "stored": {"size": c.stored.size,
                   "slots": [{"label": s.label, "offset": s.offset, "shape": list(s.shape),
                              "size": s.size} for s in c.stored.slots]},
        "psi": {"size": c.psi_size,
                "slots": [{"index": s.index, "label": s.label, "kind": s.kind,
                           "nominal": float(c.nominal_psi[s.index])} for s in c.psi_slots]},
        "families": fams,
        "terms": [{"name": t.name, "shape": list(t.shape),
                   "interval": [IR.number(x) for x in t.interval]} for t in spec.terms.values()],
        "rewards": [{"name": r.name, "interval": [IR.number(x) for x in r.interval],
                     "compiled": r.name in c.analysis.rewards} for r in spec.rewards.values()],
        "warnings": [d.to_dict() for d in c.warnings],
    }


def _tables(c: CompiledSpec):
    from rich.markup import escape
    from rich.table import Table

    spec = c.spec
    t_sig = Table(title="signals")
    for col in ("signal", "shape"):
        t_sig.add_column(col)
    for n, s in c.signals:
        t_sig.add_row(n, _shape(s))
    t_st = Table(title=f"stored: {c.stored.size} floats per env step")
    for col in ("offset", "slot", "shape"):
        t_st.add_column(col)
    for s in c.stored.slots:
        t_st.add_row(str(s.offset), escape(s.label), _shape(s.shape))
    t_psi = Table(title=f"psi: {c.psi_size} slots")
    for col in ("index", "slot", "kind", "nominal"):
        t_psi.add_column(col)
    for s in c.psi_slots:
        t_psi.add_row(str(s.index), escape(s.label), s.kind, f"{c.nominal_psi[s.index]:g}")
    t_fam = Table(title="families")
    for col in ("family", "kind", "members", "cond", "varies"):
        t_fam.add_column(col)
    for name in c.families:
        f = c.family(name)
        size = "continuous" if f.size is None else f"{f.size} + nominal"
        cond = "index" if f.cond_dim == 0 else f"vector[{f.cond_dim}]"
        t_fam.add_row(name, f.kind, size, cond,
                      escape(", ".join(c.psi_slots[s].label for s in f.slots)))
    t_rng = Table(title="proven ranges")
    for col in ("declaration", "name", "range"):
        t_rng.add_column(col)
    for t in spec.terms.values():
        t_rng.add_row("term", t.name, _range(t.interval))
    for r in spec.rewards.values():
        t_rng.add_row("reward", r.name, _range(r.interval))
    return [t_sig, t_st, t_psi, t_fam, t_rng]


def render_text(c: CompiledSpec, width: int = 100) -> str:
    """The summary tables as plain text (what `summary.txt` holds)."""
    from rich.console import Console

    buf = io.StringIO()
    console = Console(file=buf, width=width, color_system=None, highlight=False)
    console.print(f"{c.spec.path}  sha256 {c.hash}  seed {c.seed}", markup=False)
    for table in _tables(c):
        console.print(table)
    return buf.getvalue()


def run_compile(path: Path, out: Path | None = None, as_json: bool = False, seed: int = 0) -> int:
    """Compile `path`; with `out`, write DIR/<name>.ir.json, DIR/<name>.sha256, DIR/summary.txt.

    0 on success (warnings allowed), 2 when a file cannot be read or written; spec errors raise
    (the CLI prints them, exit 1), or with `as_json` print as JSON and give 1."""
    from rich.console import Console

    from rewardlang.loader import load

    try:
        spec = load(str(path))
        compiled = compile(spec, seed=seed)
    except OSError as exc:
        return unreadable(path, exc)
    except SpecError as err:
        if not as_json:
            raise
        return errors_as_json(err)
    seen = {(d.code, d.message) for d in spec.warnings}  # check found these already
    notes = list(spec.warnings) + [d for d in compiled.warnings if (d.code, d.message) not in seen]
    if notes:
        print_diagnostics(notes, spec.source)
    if out is not None:
        try:
            write_artifact(compiled, Path(out))
            (Path(out) / "summary.txt").write_text(render_text(compiled))
            (Path(out) / "summary.json").write_text(json.dumps(summary(compiled), indent=1) + "\n")
        except OSError as exc:
            print(f"error: cannot write {out}: {exc.strerror or exc}", file=sys.stderr)
            return 2
    if as_json:
        print(json.dumps(summary(compiled), indent=1))
    else:
        console = Console()
        console.print(f"{spec.path}  sha256 {compiled.hash}  seed {seed}", markup=False,
                      style="bold")
        for table in _tables(compiled):
            console.print(table)
        if out is not None:
            console.print(f"wrote {out}")
    return 0
