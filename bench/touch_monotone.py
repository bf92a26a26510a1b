"""Do touches ever hurt? Per strategy and number of exact touches k, the mean AbsRel and RMSE
against no touches, and, with a second run of the same scenes, the new ensemble against today's, paired per scene.

    python -m bench.touch_monotone NEW.json [--before OLD.json] [--label NAME] [--markdown PATH]

NEW.json and OLD.json are ``probemde benchmark --json`` files over the same seeds. "Never worse" means: for every
strategy and k, the mean after k touches is at most the mean with none (the table gives the difference, its 95 % CI
and the paired t-test p; a positive difference is a failure whatever its p).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from probemde_core.errors import ProbeMDEError
from probemde_core.evaluation.paired_runs import paired

METRICS = (("abs_rel", "AbsRel", 1.0, "{:.4f}", "{:+.4f}"), ("rmse", "RMSE [mm]", 1e3, "{:.2f}", "{:+.2f}"))


def per_k(doc: dict, strategy: str, key: str) -> tuple[list[int], np.ndarray]:
    """Touch counts after each iteration and the (scenes, iterations + 1) values of ``key``."""
    per = doc["per_scene"][strategy]
    values = np.array([[m[key] for m in run] for run in per["metrics"]], dtype=np.float64)
    return [i * int(doc["config"]["per_iteration"]) for i in range(values.shape[1])], values


def table(new: dict, before: dict | None) -> list[dict]:
    """One row per strategy, metric and k > 0."""
    rows = []
    for strategy in (s for s in new["per_scene"] if "metrics" in new["per_scene"][s]):
        for key, *_ in METRICS:
            ks, v = per_k(new, strategy, key)
            old = None
            if before and strategy in before["per_scene"]:
                if before["per_scene"][strategy]["seeds"] != new["per_scene"][strategy]["seeds"]:
                    raise ProbeMDEError(f"the two runs' {strategy} rows are not over the same scenes")
                old = per_k(before, strategy, key)[1]
            for i, k in enumerate(ks[1:], start=1):
                row = {"strategy": strategy, "metric": key, "k": k, "vs_none": paired(v[:, 0], v[:, i])}
                if old is not None and old.shape == v.shape:
                    row["vs_before"] = paired(old[:, i], v[:, i])
                    row["before_vs_none"] = paired(old[:, 0], old[:, i])
                rows.append(row)
    return rows


def markdown(rows: list[dict], label: str) -> str:
    """The table: per strategy and k, both metrics after k touches, their change against none, and against before."""
    has_before = any("vs_before" in r for r in rows)
    head = ["strategy", "k"]
    for _, name, *_ in METRICS:
        head += [f"{name} ({label})", "vs 0 touches (95 % CI, p)"] + (["before", "new − before (p)"] if has_before
                                                                      else [])
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    by = {(r["strategy"], r["k"], r["metric"]): r for r in rows}
    for strategy, k in dict.fromkeys((r["strategy"], r["k"]) for r in rows):
        cells = [strategy, str(k)]
        for key, _, scale, fmt, signed in METRICS:
            r = by[(strategy, k, key)]
            d = r["vs_none"]
            flag = " **worse**" if d["diff"] > 0 else ""
            cells += [fmt.format(d["b"] * scale),
                      f"{signed.format(d['diff'] * scale)} ±{fmt.format(d['ci95'] * scale)}, p {d['p']:.2g}{flag}"]
            if has_before:
                b = r.get("vs_before")
                cells += ([fmt.format(b["a"] * scale), f"{signed.format(b['diff'] * scale)} (p {b['p']:.2g})"] if b
                          else ["–", "–"])
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("new", help="probemde benchmark --json of the ensemble under test")
    ap.add_argument("--before", help="the same scenes' benchmark JSON with today's ensemble, for the paired comparison")
    ap.add_argument("--label", default="new", help="column label of NEW (default 'new')")
    ap.add_argument("--markdown", help="also write the table here")
    ap.add_argument("--json", help="also write the rows here")
    a = ap.parse_args(argv)
    try:
        new = json.loads(Path(a.new).read_text())
        before = json.loads(Path(a.before).read_text()) if a.before else None
        rows = table(new, before)
    except (OSError, ValueError, KeyError, ProbeMDEError) as exc:
        ap.error(f"cannot read the runs: {exc}")
    text = markdown(rows, a.label)
    print(text)
    worse = sorted({(r["strategy"], r["k"]) for r in rows if r["vs_none"]["diff"] > 0})
    print(f"worse than no touches (mean): {', '.join(f'{s} k={k}' for s, k in worse) if worse else 'none'}")
    if a.markdown:
        Path(a.markdown).write_text(text)
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1))
    print(f"reproduce: python -m bench.touch_monotone {a.new}" + (f" --before {a.before}" if a.before else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
