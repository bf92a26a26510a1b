"""Turn a block of benchmark chunks (the old `probemde block` directory: block.json and chunk_A_B.json files,
each a `probemde benchmark --json` document) into a run directory (plan.json and rows.jsonl) that
`probemde run report` reads, so the block's figures can be recomputed from its raw rows.

    python -m bench.chunks_to_run runs/block470 --out runs/block470 --planner lookahead \
        --baselines spaced_random,farthest_point [--test t] [--multiplicity none] [--remove-chunks]

The chunks predate provenance: the plan and every row record the block's commit and the precision its chunks
name, and no content hashes (None), so the rows agree with the plan and with nothing else. The plan says that its
decision rule was written down from the docs after the block ran.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from probemde_core.evaluation import run_dir
from probemde_core.evaluation.uncertainty_quality import NOMINAL_LEVELS
from probemde_core.evaluation.provenance import DECIDING

#: the config keys a chunk sets for itself
PER_CHUNK = ("seeds", "scenes", "jobs")


def chunk_docs(block: Path) -> list[dict]:
    """The block's finished chunks in seed order; SystemExit if their settings differ."""
    paths = sorted((p for p in block.glob("chunk_*_*.json") if not p.name.endswith(".partial.json")),
                   key=lambda p: int(p.stem.split("_")[1]))
    docs = [json.loads(p.read_text()) for p in paths]
    if not docs:
        sys.exit(f"no chunk_*_*.json in {block}")
    first = {k: v for k, v in docs[0]["config"].items() if k not in PER_CHUNK}
    for p, d in zip(paths, docs):
        if {k: v for k, v in d["config"].items() if k not in PER_CHUNK} != first:
            sys.exit(f"{p.name} was run with other settings than {paths[0].name}")
    return docs


def rows_of(doc: dict, provenance: dict, plan_sha: str) -> list[dict]:
    """One row per (scene, strategy) of a benchmark JSON's per_scene section."""
    rows = []
    for name, per in doc["per_scene"].items():
        for k, seed in enumerate(per["seeds"]):
            run = {"metrics": per["metrics"][k]}
            for key, field in (("attempts", "probes"), ("contacts", "contacts"), ("u_total", "u_total"),
                               ("probing_s", "probing_s"), ("body_press_m", "body_press_m")):
                if key in per:
                    run[field] = per[key][k]
            if "uncertainty" in per:
                run["uncertainty"] = [{**u, "coverage": dict(zip(map(str, NOMINAL_LEVELS), u["coverage"]))}
                                      for u in per["uncertainty"][k]]
            rows.append({"seed": int(seed), "plan": plan_sha, "strategy": name, "run": run,
                         "provenance": provenance, "finished": None})
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.chunks_to_run", description=__doc__.split("\n\n")[0])
    p.add_argument("block", type=Path, help="the block's directory (block.json and its chunks)")
    p.add_argument("--out", type=Path, required=True, help="the run directory to write (may be the block's)")
    p.add_argument("--planner", required=True)
    p.add_argument("--baselines", required=True)
    p.add_argument("--test", choices=run_dir.TESTS, default="t")
    p.add_argument("--multiplicity", choices=run_dir.MULTIPLICITY, default="none")
    p.add_argument("--remove-chunks", action="store_true", help="delete the chunk files once the rows are written")
    args = p.parse_args(argv)
    block = json.loads((args.block / "block.json").read_text())
    docs = chunk_docs(args.block)
    config = {k: v for k, v in docs[0]["config"].items() if k not in PER_CHUNK}
    provenance = {**{k: None for k in DECIDING}, "precision": config.get("precision"), "commit": block["commit"],
                  "recorded": "before run directories: no content hashes"}
    passed = list(block["benchmark_args"])
    if "--jobs" in passed:                                  # how it ran, not what: the run's to set now
        del passed[passed.index("--jobs"):passed.index("--jobs") + 2]
    plan = run_dir.make_plan(tuple(block["seeds"]), passed, config["strategies"], args.planner,
                             [b for b in args.baselines.split(",") if b], "abs_rel", args.test, args.multiplicity,
                             0.05, provenance, benchmark=config)
    plan["created"] = None
    plan["note"] = (f"converted by bench.chunks_to_run from the chunks of {args.block} (block.json's plan and "
                    "commit); the test and its level are the ones docs/BENCHMARKS.md says were fixed before the "
                    "block ran, written into this plan after it")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / run_dir.PLAN_FILE).write_text(json.dumps(plan, indent=1) + "\n", encoding="utf-8")
    sha = run_dir.plan_hash(args.out)
    rows = [r for d in docs for r in rows_of(d, provenance, sha)]
    rows.sort(key=lambda r: (r["seed"], config["strategies"].index(r["strategy"])))
    with open(args.out / run_dir.ROWS_FILE, "w", encoding="utf-8") as fh:
        fh.writelines(json.dumps(r, separators=(",", ":")) + "\n" for r in rows)
    if args.remove_chunks:
        for path in args.block.glob("chunk_*_*.json"):
            path.unlink()
        (args.block / "block.json").unlink()
    print(f"{len(rows)} rows of {len(rows) // len(config['strategies'])} scenes written to {args.out}")
    print(f"reproduce: python -m bench.chunks_to_run {args.block} --out {args.out} --planner {args.planner} "
          f"--baselines {args.baselines} --test {args.test} --multiplicity {args.multiplicity}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
