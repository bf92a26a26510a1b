"""`probemde train`: train the MDE ensemble (K members) and the RGB-only baseline on a dataset."""
from __future__ import annotations

import argparse
from pathlib import Path

from probemde_core.errors import ProbeMDEError
from probemde_core.io_utils import write_json
from probemde_core.training import PROFILES, settings_from_profile
from probemde_core.training.profile import load_touch_noise

from .common import add_engine_choice, add_json_option, non_negative_float, positive_int, probability, progress, seed


def register(sub) -> None:
    p = sub.add_parser(
        "train", help="train the depth ensemble and the RGB-only baseline",
        description="Train K ensemble members (different seeds, same data) and the RGB-only 'No Sparse "
                    "Ground-Truth' model on a dataset from `probemde generate` / `probemde import`, keeping "
                    "each model's weights of the epoch with the lowest validation loss. Re-running the same "
                    "command resumes where it stopped (after the last epoch, or within one: --save-every). "
                    "Runs under torchrun for several processes/GPUs (DistributedDataParallel; the global batch "
                    "is split across ranks).",
        epilog="Example: probemde train --data data/cpu --out out/ensemble --profile cpu")
    p.add_argument("--data", type=Path, required=True, metavar="DIR", help="dataset directory (with manifest.json)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR",
                   help="output directory: ensemble.json, member_*/rgb_only weights, training_log.json, resume/")
    p.add_argument("--profile", choices=PROFILES, default="cpu",
                   help="config/profiles/<name>.yaml: resolution, widths, epochs, batch ... (default: cpu)")
    p.add_argument("--epochs", type=positive_int, default=None, metavar="N", help="epochs per model (default: profile)")
    p.add_argument("--members", type=positive_int, default=None, metavar="K",
                   help="ensemble members (default: profile, 3)")
    p.add_argument("--batch-size", type=positive_int, default=None, metavar="B",
                   help="global batch size (default: profile)")
    p.add_argument("--max-frames", type=positive_int, default=None, metavar="N",
                   help="use only the first N frames of the train and the val split (default: all)")
    p.add_argument("--seed", type=seed, default=None, metavar="S",
                   help="base seed: member k uses S+k, the RGB-only model S+1000 (default: profile, 0)")
    p.add_argument("--precision", choices=("auto", "fp32", "bf16"), default=None,
                   help="training autocast precision (default: the profile's; auto = bf16 where the hardware does "
                        "it natively, e.g. AMX, else fp32)")
    p.add_argument("--device", default="auto", metavar="DEV",
                   help="auto (CUDA if available), cpu, cuda or cuda:N (default: auto)")
    p.add_argument("--threads", type=positive_int, default=None, metavar="N",
                   help="CPU threads for torch (default: torch's choice)")
    p.add_argument("--no-rgb-only", action="store_true", help="skip the RGB-only baseline model")
    p.add_argument("--save-every", type=non_negative_float, default=None, metavar="SECONDS",
                   help="also write the resumable state within an epoch every SECONDS of training, so a killed "
                        "run loses at most that much (default 600; 0: after whole epochs only; one process only)")
    p.add_argument("--models", type=_model_names, default=None, metavar="NAMES",
                   help="train only these of the run's models, comma-separated (member_0 ... member_<K-1>, "
                        "rgb_only), e.g. one process per core into the same --out; the ensemble is written by the "
                        "same command without --models afterwards, which skips the finished models")
    p.add_argument("--heads-on", metavar="DIR", default=None,
                   help="keep the members of this ensemble (a directory, or a shipped name such as cpu_si) frozen "
                        "and train only their variance heads (profiles with heteroscedastic: true); its RGB-only "
                        "model is copied")
    p.add_argument("--init-from", metavar="DIR", default=None,
                   help="start every model from the same-named model of this ensemble (a directory or a shipped "
                        "name) instead of a random initialisation; same widths, any resolution, e.g. the 64x64 "
                        "cpu_si members to fine-tune the 128x128 standard_si profile")
    p.add_argument("--variance-head", choices=("local", "context"), default=None,
                   help="form of the variance heads: 'local' (a small head on the last features) or 'context' "
                        "(also the coarser decoder stages and where the touches are) (default: the profile's)")
    p.add_argument("--touch-noise", metavar="YAML", default=None,
                   help="touch-noise model in config/ added to the training touches, e.g. touch_noise.yaml "
                        "(measured from the arm by probemde calibrate); 'none' trains on exact touches "
                        "(default: the profile's)")
    p.add_argument("--reach-touches", type=probability, default=None, metavar="P",
                   help="draw this share (0-1) of the training and validation sparse sets among the pixels the "
                        "simulated arms reach in each frame, shaped like the arms' touches (beyond the paper; the "
                        "masks are computed once into --out; default: the profile's, 0)")
    p.add_argument("--dense-clusters", type=probability, default=None, metavar="Q",
                   help="draw this share (0-1) of the sparse sets as dense clusters: many touches within a few "
                        "pixels, as greedy planners and repeated touches give (beyond the paper; default: the "
                        "profile's)")
    p.add_argument("--jobs", metavar="N", type=positive_int, default=None,
                   help="with --engine ray: train up to N models at once, each its own task with --threads torch "
                        "threads (default 1) (default: as many as the cluster has CPUs for)")
    add_engine_choice(p)
    add_json_option(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from probemde_core.engine import check_engine
    from probemde_core.training import train, train_on_engine                 # torch: only when run

    check_engine(args.engine, args.address)
    if args.jobs is not None and args.engine == "local":
        raise ProbeMDEError("--jobs trains models side by side on Ray: use it with --engine ray (locally, train "
                            "with --models in several processes, or under torchrun)")

    settings = settings_from_profile(
        args.profile, epochs=args.epochs, members=args.members, batch_size=args.batch_size,
        max_frames=args.max_frames, seed=args.seed, precision=args.precision, device=args.device,
        threads=args.threads, rgb_only=False if args.no_rgb_only else None,
        touch_noise=None if args.touch_noise is None else load_touch_noise(
            None if args.touch_noise == "none" else args.touch_noise),
        heads_on=args.heads_on, init_from=args.init_from, variance_head=args.variance_head, only=args.models,
        save_every_s=args.save_every, reach_probability=args.reach_touches,
        dense_cluster_probability=args.dense_clusters)
    if args.engine == "ray":
        result = train_on_engine(args.data, args.out, settings, engine="ray", workers=args.jobs,
                                 address=args.address, progress=progress, log=print)
    else:
        result = train(args.data, args.out, settings, progress=progress, log=print)
    if int(result.get("world_size", 1)) > 1 and not _is_rank0():
        return 0
    for m in result["models"]:
        print(f"{m['model']}: best val loss {m['best_val_loss']:.5f} at epoch {m['best_epoch']}")
    if not result.get("partial"):
        print(f"ensemble written to {args.out} ({result['train_seconds']:.0f} s of training)")
    if args.json:
        write_json(args.json, result)
    return 0


def _model_names(text: str) -> tuple[str, ...]:
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    if not names:
        raise argparse.ArgumentTypeError("expected model names such as member_1,rgb_only")
    return names


def _is_rank0() -> bool:
    import os
    return int(os.environ.get("RANK", "0")) == 0
