"""Snapshot the first K members of a training run (or an ensemble) as an ensemble directory the benchmarks load.

Each member is the finished one if there is one, else the best weights so far of the member in training (its
resume state); a finished ensemble is cut down to K members, so a one-member snapshot can be compared with one
member of another ensemble (``bench.upsample --weights A --native B``). A tool for watching a long run, never a
model to ship. ``--to`` must be new, empty, or an earlier snapshot (it is replaced).

    python -m bench.training_snapshot --train out/standard --to /tmp/standard_m1 [--members 1]
    python -m bench.training_snapshot --train src/probemde_core/probemde_core/weights/cpu --to /tmp/cpu_m1
"""
from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from probemde_core.model.checkpoint import load_tensors, read_checkpoint_config, save_checkpoint, write_ensemble_index
from probemde_core.model.sparse import depth_encoding
from probemde_core.model.unet import DepthUNet


def _member_from_state(state_json: Path, to: Path) -> dict:
    """The best weights so far of a member in training, saved as a checkpoint at ``to``; its config."""
    state = json.loads(state_json.read_text())
    key = state["run_key"]
    tensors = load_tensors(state_json.parent / state["tensors"])
    model = DepthUNet(key["widths"], key["sparse_channels"], convs_per_stage=key["convs_per_stage"],
                      log_variance_head=key["heteroscedastic"],
                      log_variance_context=key["heteroscedastic"] and key["variance_head"] == "context")
    model.load_state_dict({k[len("best."):]: v for k, v in tensors.items() if k.startswith("best.")})
    config = {"profile": key["profile"], "resolution": key["resolution"],
              "depth_encoding": depth_encoding(key["sparse_encoding"]), "model": state["model"], "kind": "member",
              "seed": key["model_seed"], "val_loss": state["best_val_loss"], "epoch": state["best_epoch"],
              "snapshot_of": str(state_json)}
    save_checkpoint(to, model, config)
    return config


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--train", type=Path, required=True,
                   help="a `probemde train --out` directory (finished or not) or an ensemble directory")
    p.add_argument("--to", type=Path, required=True,
                   help="ensemble directory to write: new, empty, or an earlier snapshot (replaced)")
    p.add_argument("--members", type=int, default=1, help="how many members, member_0 first (default: 1)")
    args = p.parse_args(argv)
    if args.members < 1:
        p.error("--members must be >= 1")
    if args.to.exists() and any(args.to.iterdir()):
        index = args.to / "ensemble.json"
        if not (index.is_file() and "snapshot_of" in json.loads(index.read_text())):
            p.error(f"--to {args.to} exists and is not an earlier snapshot: choose a new directory")
        shutil.rmtree(args.to)
    args.to.mkdir(parents=True, exist_ok=True)
    names, configs = [], []
    for k in range(args.members):
        name = f"member_{k}"
        finished, state = args.train / f"{name}.json", args.train / "resume" / f"{name}.json"
        if finished.is_file():
            for suffix in (".json", ".safetensors"):
                shutil.copy(args.train / f"{name}{suffix}", args.to / f"{name}{suffix}")
            configs.append(read_checkpoint_config(args.to / f"{name}.json"))
            how = "finished"
        elif state.is_file():
            configs.append(_member_from_state(state, args.to / name))
            how = f"best of {configs[-1]['epoch']} epoch(s) so far"
        else:
            break
        names.append(name)
        print(f"{name}: {how} (val loss {configs[-1]['val_loss']:.4f})")
    if not names:
        p.error(f"no member_0 in {args.train} (neither finished nor in training)")
    first = configs[0]
    write_ensemble_index(args.to, names, None, {"profile": first["profile"], "resolution": first["resolution"],
                                                "snapshot_of": str(args.train)})
    print(f"{len(names)}-member snapshot of {args.train} in {args.to}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
