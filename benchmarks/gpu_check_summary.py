"""The summary of `gpu_check.sh`, in Markdown, from the files it wrote: python gpu_check_summary.py OUT_DIR."""

import json
import sys
from pathlib import Path

UPDATES = ("simbav2_update", "brc_update")
END_TO_END = ("simbav2_train_throughput", "brc_train_throughput")


def summary(out: Path) -> str:
    load = lambda name: json.loads((out / f"{name}.json").read_text())  # noqa: E731
    lines = ["# GPU check", "", f"device: {(out / 'device.txt').read_text().strip()}", "",
             "| update benchmark | setting | updates/s (wall) |", "| --- | --- | ---: |"]
    lines += [f"| {name} | {setting} | {r['updates_per_s']:.2f} |"
              for name in UPDATES for setting, r in load(name)["results"].items()]
    lines += ["", "| ratio (same run) | wall |", "| --- | ---: |"]
    lines += [f"| {pair} | {r['updates_per_s']:.3f} |" for name in UPDATES for pair, r in load(name)["ratios"].items()]
    lines += ["", "| end to end | baseline env steps/s | RCRL env steps/s | RCRL / baseline, wall and CPU "
              "(median of rounds) | host batch / update |", "| --- | ---: | ---: | ---: | ---: |"]
    for name in END_TO_END:
        r = load(name)
        base, rcrl = r["results"]
        host = next(iter(r["host_batch_s"].values())) / r["update_s"]
        lines.append(f"| {name} | {base['env_steps_per_s']:.1f} | {rcrl['env_steps_per_s']:.1f} | "
                     f"{r['rcrl_over_baseline']['wall']:.3f}, {r['rcrl_over_baseline']['cpu']:.3f} | {host:.1%} |")
    records = [json.loads(line) for line in (out / "run" / "metrics.jsonl").read_text().splitlines()]
    train = [r for r in records if r["kind"] == "train"][-1]
    evals = ", ".join(f"{r['return']:.1f} at {r['step']}" for r in records if r["kind"] == "eval")
    lines += ["", f"20k-step run: {train['step']} env steps, {train['updates']} updates, last "
              f"{train['perf/env_steps_per_s']:.1f} env steps/s and {train['perf/updates_per_s']:.1f} "
              f"updates/s; evaluation returns {evals or 'none'}"]
    return "\n".join(lines)


if __name__ == "__main__":
    print(summary(Path(sys.argv[1])))
