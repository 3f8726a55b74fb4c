"""`rewardlang check`: parse and check a spec, print its diagnostics (and proven ranges)."""

from __future__ import annotations

import json
import math
from pathlib import Path

from rewardlang.commands import EXIT_USAGE, errors_as_json, unreadable
from rewardlang.diagnostics import SpecError, print_diagnostics
from rewardlang.loader import load
from rewardlang.spec import Spec


def run_check(path: Path, as_json: bool = False, show_ranges: bool = False) -> int:
    """0 when the spec is valid (warnings allowed), 2 when the file cannot be read; spec errors
    raise (the CLI prints them and exits 1), or print as JSON and give 1 with `as_json`."""
    try:
        spec = load(path, cached_env=True)
    except OSError as exc:
        if as_json:
            print(json.dumps({"ok": False, "error": f"cannot read {path}: {exc.strerror or exc}",
                              "diagnostics": []}, indent=2))
            return EXIT_USAGE
        return unreadable(path, exc)
    except SpecError as err:
        if not as_json:
            raise
        return errors_as_json(err)
    if as_json:
        report = {"ok": True, "diagnostics": [d.to_dict() for d in spec.warnings]}
        if show_ranges:
            report["ranges"] = _ranges(spec)
        print(json.dumps(report, indent=2))
        return 0
    print_diagnostics(spec.warnings, spec.source)
    _print_summary(spec, show_ranges)
    return 0


def _number(x: float):
    """JSON has no infinity: infinite bounds are written as strings."""
    return x if math.isfinite(x) else ("inf" if x > 0 else "-inf")


def _ranges(spec: Spec) -> dict:
    return {
        "signals": {
            n: {
                "shape": None if s.shape is None else list(s.shape),
                "declared": None if s.range is None else [_number(v) for v in s.range],
            }
            for n, s in spec.signals.items()
        },
        "terms": {
            n: {
                "shape": None if t.shape is None else list(t.shape),
                "interval": [_number(v) for v in t.interval],
            }
            for n, t in spec.terms.items()
        },
        "rewards": {n: {"interval": [_number(v) for v in r.interval]} for n, r in spec.rewards.items()},
    }


def _print_summary(spec: Spec, show_ranges: bool) -> None:
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    console = Console(highlight=False, soft_wrap=True)
    counts = (
        f"{len(spec.signals)} signals, {len(spec.terms)} terms, {len(spec.rewards)} rewards, "
        f"{len(spec.families)} families"
    )
    console.print(
        f"[green]ok[/green] {escape(str(spec.path))}: {counts}; nominal {escape(_instance(spec.nominal))}"
    )
    if not show_ranges:
        return
    table = Table("kind", "name", "shape", "proven range")
    for name, s in spec.signals.items():
        declared = "declared " + _interval(s.range) if s.range else ""
        table.add_row("signal", name, "unknown" if s.shape is None else str(s.shape), declared)
    for name, t in spec.terms.items():
        table.add_row("term", name, "unknown" if t.shape is None else str(t.shape), _interval(t.interval))
    for name, r in spec.rewards.items():
        table.add_row("reward", name, "()", _interval(r.interval))
    console.print(table)


def _interval(iv: tuple[float, float]) -> str:
    return f"[{iv[0]:g}, {iv[1]:g}]"


def _instance(inst) -> str:
    if not inst.args:
        return inst.reward
    return f"{inst.reward}({', '.join(f'{k}={v:g}' for k, v in inst.args)})"
