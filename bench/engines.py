"""Throughput of the benchmark (scenes per hour) on each engine, side by side in one run on validation scenes (never
test scenes): the local engine with one and two workers, Ray's local instance with one and two, and Ray on a
loopback-only two-node ``Cluster`` (one CPU a node) with two; for exact (ground-truth) touches and arm touches.

    python -m bench.engines [--seeds A:B] [--arm-seeds A:B] [--probe gt|arm|both] [--skip-cluster]

Exact touches: the shipped 64x64 'cpu' ensemble, random and probemde, 5 iterations of 5. Arm touches: both arms,
the predicted reach mask, the default probing policy (as `probemde benchmark --probe arm` builds them), the 64x64
arm study ensemble ('noise_aware', bench.validation.arm_study_weights), spaced_random and probemde, 5 x 5. Every
row benchmarks the same scenes; one untimed scene in this process first (numba kernels, arm tables), which the
forked workers inherit and Ray's fresh worker processes do not (that is part of Ray's overhead).

A Ray row's wall time is split into starting Ray (ray_engine.start_ray, the engine's own call; for the cluster:
the two nodes and ray.init), the run_benchmark call (actors started, the task shipped, the scenes) and the
shutdown; scenes/hour are given on the whole and on the run alone, and Ray's wall time as a ratio of the local
engine's at the same worker count. The local engine with 1 worker runs in this process with torch's own threads;
with 2 it forks processes of one torch thread each, as Ray's actors use. Every 2-worker row's per-scene results
(BenchmarkResult.to_json()["per_scene"]) must equal the local 2-worker row's bit for bit, and so must Ray's
1-worker row's (one torch thread too); the local 1-worker row's equality is shown, not required.
"""
from __future__ import annotations

import os

# read when ray is imported: a loopback Cluster's nodes then register at 127.0.0.1, not the outward address
os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402

import torch  # noqa: E402

from bench.validation import STUDY_WEIGHTS, arm_study_weights  # noqa: E402
from probemde_core.errors import ProbeMDEError  # noqa: E402
from probemde_core.evaluation import benchmark as bm  # noqa: E402
from probemde_core.model.ensemble import Ensemble  # noqa: E402
from probemde_core.planning import with_arm_touch_options  # noqa: E402
from probemde_core.sensing import make_touch_sensor  # noqa: E402

DEFAULT_GT_SEEDS = "100000:100048"
DEFAULT_ARM_SEEDS = "100000:100008"
GT_STRATEGIES = ["random", "probemde"]
ARM_STRATEGIES = ["spaced_random", "probemde"]
ITERATIONS, PER_ITERATION = 5, 5
LOOPBACK = "127.0.0.1"

#: row label -> (engine, workers, where Ray runs)
ROWS = {"local, 1 worker": ("local", 1, None),
        "local, 2 workers": ("local", 2, None),
        "ray, 1 worker, local instance": ("ray", 1, "instance"),
        "ray, 2 workers, local instance": ("ray", 2, "instance"),
        "ray, 2 workers, 2-node cluster": ("ray", 2, "cluster")}
REFERENCE = "local, 2 workers"


def _seed_range(ap: argparse.ArgumentParser, text: str, option: str) -> range:
    try:
        lo, hi = (int(x) for x in text.split(":"))
    except ValueError:
        ap.error(f"{option} expects A:B, got '{text}'")
    seeds = range(lo, hi)
    if not seeds:
        ap.error(f"{option} {text} is empty")
    try:
        bm.check_seeds(seeds, "val")
    except ProbeMDEError as exc:
        ap.error(f"{option}: {exc}")
    return seeds


def _kinds(probe: str, gt_seeds: range, arm_seeds: range) -> dict[str, dict]:
    """touch kind -> run_benchmark's keyword arguments (all but the engine's)."""
    kinds: dict[str, dict] = {}
    if probe in ("gt", "both"):
        kinds["gt"] = dict(ensemble=Ensemble.load(STUDY_WEIGHTS), seeds=list(gt_seeds), strategies=GT_STRATEGIES,
                           world=make_touch_sensor("gt"), planner_config={}, weights=STUDY_WEIGHTS)
    if probe in ("arm", "both"):
        from probemde_core.arm.arm_config import arm_selection, load_arm_configs
        from probemde_core.arm.policy import DEFAULT_POLICY

        weights = arm_study_weights()
        world = make_touch_sensor("arm", cfg=load_arm_configs(arm_selection("both")), mask_from="predicted",
                                  policy=DEFAULT_POLICY)
        kinds["arm"] = dict(ensemble=Ensemble.load(weights), seeds=list(arm_seeds), strategies=ARM_STRATEGIES,
                            world=world, planner_config=with_arm_touch_options({}, ARM_STRATEGIES), weights=weights)
    return kinds


def _benchmark(kind: dict, seeds: list[int], **engine) -> bm.BenchmarkResult:
    return bm.run_benchmark(kind["ensemble"], seeds, iterations=ITERATIONS, per_iteration=PER_ITERATION,
                            strategies=kind["strategies"], planner_config=kind["planner_config"], world=kind["world"],
                            split="val", **engine)


def _start_cluster():
    """A loopback-only two-node Cluster of one CPU a node, and ray joined to it (all nodes checked at 127.0.0.1)."""
    import ray
    from ray.cluster_utils import Cluster

    cluster = Cluster()
    for _ in range(2):
        cluster.add_node(num_cpus=1, node_ip_address=LOOPBACK, include_dashboard=False)
    ray.init(address=cluster.address, _node_ip_address=LOOPBACK, logging_level="ERROR")
    nodes = [n for n in ray.nodes() if n.get("Alive")]
    addresses = sorted({n["NodeManagerAddress"] for n in nodes})
    assert len(nodes) == 2 and addresses == [LOOPBACK], \
        f"cluster nodes {len(nodes)} at {addresses}, expected 2 at {LOOPBACK}"
    assert int(ray.cluster_resources().get("CPU", 0)) == 2, ray.cluster_resources()
    return ray, cluster


def _row(kind: dict, engine: str, workers: int, where: str | None) -> dict:
    """One row's timings and per-scene results."""
    seeds = kind["seeds"]
    start_s = stop_s = 0.0
    ray = cluster = None
    if engine == "ray":
        t0 = time.perf_counter()
        if where == "cluster":
            ray, cluster = _start_cluster()
        else:
            from probemde_core.ray_engine import start_ray

            ray, started = start_ray(None, workers)
            assert started, "ray was already initialised"
            nodes = {n["NodeManagerAddress"] for n in ray.nodes() if n.get("Alive")}
            assert nodes == {LOOPBACK}, f"the local instance's nodes are at {sorted(nodes)}"
        start_s = time.perf_counter() - t0
    try:
        t0 = time.perf_counter()
        result = _benchmark(kind, seeds, jobs=workers, engine=engine)
        run_s = time.perf_counter() - t0
    finally:
        if ray is not None:
            t0 = time.perf_counter()
            ray.shutdown()
            if cluster is not None:
                cluster.shutdown()
            stop_s = time.perf_counter() - t0
    return {"start_s": start_s, "run_s": run_s, "stop_s": stop_s, "total_s": start_s + run_s + stop_s,
            "scenes": len(seeds), "per_scene": json.dumps(result.to_json()["per_scene"], sort_keys=True)}


def _differences(a: str, b: str) -> int:
    """How many numbers (and other leaves) of two per-scene JSON texts differ."""
    def leaves(x, path=()):
        if isinstance(x, dict):
            for k in sorted(x):
                yield from leaves(x[k], path + (k,))
        elif isinstance(x, list):
            for i, v in enumerate(x):
                yield from leaves(v, path + (i,))
        else:
            yield path, x
    la, lb = dict(leaves(json.loads(a))), dict(leaves(json.loads(b)))
    return sum(la.get(k, object()) != lb.get(k, object()) for k in set(la) | set(lb))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", default=None,
                    help=f"validation seed range A:B of every row (default {DEFAULT_GT_SEEDS} for exact touches, "
                         f"{DEFAULT_ARM_SEEDS} for arm touches)")
    ap.add_argument("--arm-seeds", default=None,
                    help="validation seed range A:B of the arm-touch rows (default: --seeds if given, else "
                         f"{DEFAULT_ARM_SEEDS})")
    ap.add_argument("--probe", choices=("gt", "arm", "both"), default="both", help="touch kinds (default both)")
    ap.add_argument("--skip-cluster", action="store_true", help="leave out the 2-node Ray cluster row")
    a = ap.parse_args(argv)
    gt_seeds = _seed_range(ap, a.seeds or DEFAULT_GT_SEEDS, "--seeds")
    arm_seeds = _seed_range(ap, a.arm_seeds or a.seeds or DEFAULT_ARM_SEEDS, "--arm-seeds")

    threads = torch.get_num_threads()
    rows = {k: v for k, v in ROWS.items() if not (a.skip_cluster and v[2] == "cluster")}
    kinds = _kinds(a.probe, gt_seeds, arm_seeds)
    print(f"{os.cpu_count()} CPUs ({platform.processor() or platform.machine()}), torch {torch.__version__} with "
          f"{threads} threads in this process, {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC; "
          f"{ITERATIONS} iterations x {PER_ITERATION} probes")
    failed = []
    for name, kind in kinds.items():
        seeds = kind["seeds"]
        print(f"\n### {'exact touches (--probe gt)' if name == 'gt' else 'arm touches (--probe arm, both arms)'}: "
              f"{len(seeds)} validation scenes {seeds[0]}:{seeds[-1] + 1}, ensemble '{kind['weights']}' "
              f"{kind['ensemble'].resolution[0]}x{kind['ensemble'].resolution[1]}, "
              f"strategies {','.join(kind['strategies'])}\n", flush=True)
        _benchmark(kind, seeds[:1], jobs=1, engine="local")                 # untimed warm-up of this process
        measured = {}
        for label, (engine, workers, where) in rows.items():
            measured[label] = _row(kind, engine, workers, where)
            m = measured[label]
            print(f"  {label}: {m['total_s']:.1f} s (start {m['start_s']:.1f}, run {m['run_s']:.1f}, "
                  f"stop {m['stop_s']:.1f})", flush=True)
        ref = measured[REFERENCE]
        print("\n| row | start s | run s | stop s | wall s | scenes/h (wall) | scenes/h (run) | "
              "wall vs local, same workers | run vs local | per-scene vs local, 2 workers |")
        print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---|")
        for label, (engine, workers, where) in rows.items():
            m = measured[label]
            local = measured["local, 1 worker" if workers == 1 else "local, 2 workers"]
            same = m["per_scene"] == ref["per_scene"]
            required = label != "local, 1 worker" and label != REFERENCE
            if required and not same:
                failed.append(f"{name}: {label}")
            diff = "(reference)" if label == REFERENCE else (
                "equal" if same else f"DIFFERENT ({_differences(m['per_scene'], ref['per_scene'])} values)")
            if label == "local, 1 worker":
                diff += " (not required)"
                label = f"local, 1 worker ({threads} torch threads)"
            ratio = "" if engine == "local" else f"{m['total_s'] / local['total_s']:.2f}x"
            run_ratio = "" if engine == "local" else f"{m['run_s'] / local['run_s']:.2f}x"
            print(f"| {label} | {m['start_s']:.1f} | {m['run_s']:.1f} | {m['stop_s']:.1f} | {m['total_s']:.1f} | "
                  f"{3600 * m['scenes'] / m['total_s']:,.0f} | {3600 * m['scenes'] / m['run_s']:,.0f} | {ratio} | "
                  f"{run_ratio} | {diff} |")
    print()
    print("per-scene results: " + ("every required row equals the local 2-worker row bit for bit" if not failed
                                   else "MISMATCH in " + "; ".join(failed)))
    command = "python -m bench.engines"
    if "gt" in kinds:
        command += f" --seeds {gt_seeds.start}:{gt_seeds.stop}"
    if "arm" in kinds:
        command += f" --arm-seeds {arm_seeds.start}:{arm_seeds.stop}"
    command += f" --probe {a.probe}" + (" --skip-cluster" if a.skip_cluster else "")
    print(f"reproduce: {command}")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
