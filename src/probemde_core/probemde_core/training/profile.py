"""Training settings: the run definition loaded from a config profile plus command-line overrides."""
from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import Any

from ..config import load_yaml
from ..errors import ProbeMDEError
from ..model import STAGES
from ..precision import PRECISIONS

#: what training runs in ('portable' pins inference kernels only)
TRAINING_PRECISIONS = tuple(p for p in PRECISIONS if p != "portable")


PROFILES = ("cpu", "cpu_si", "standard", "standard_si", "paper")
#: Seed offsets of the fixed sparse sets: training sets seed + 2000, validation sets seed + 3000.
TRAIN_SETS_SEED_OFFSET, VAL_SETS_SEED_OFFSET = 2000, 3000


#: Forms of the variance head (unet.DepthUNet): on the last features only, or with coarser context and touches.
VARIANCE_HEADS = ("local", "context")


@dataclass
class TrainSettings:
    """Everything that defines a training run (a profile plus command-line overrides)."""

    profile: str
    resolution: tuple[int, int]
    widths: list[int]
    sparse_channels: int = 16
    convs_per_stage: int = 1
    heteroscedastic: bool = False     # members also predict a log variance (Gaussian NLL), beyond the paper
    variance_head: str = "local"      # its head: 'local' (last features) or 'context' (unet.DepthUNet)
    calibrate: bool = False           # fit a variance scale of U on the val split after training (beyond the paper)
    heads_on: str | None = None       # train only variance heads on this ensemble's (frozen) members (a
                                      # directory or a shipped name, ensemble.SHIPPED_ENSEMBLES)
    init_from: str | None = None      # start each model from this ensemble's same-named model (same widths, any
                                      # resolution: the U-Net is fully convolutional), e.g. to fine-tune at 128x128
    epochs: int = 50
    batch_size: int = 8
    lr: float = 3e-4
    members: int = 3
    rgb_only: bool = True
    sets_per_image: int = 10
    empty_sets: int = 1
    val_sets_per_image: int = 4
    density: dict = field(default_factory=dict)
    stretch: dict = field(default_factory=dict)      # depth stretch augmentation: probability, range
    touch_noise: dict = field(default_factory=dict)  # touch-noise model (probemde calibrate); empty = exact touches
    precision: str = "fp32"           # training autocast: auto (bf16 where native), fp32 or bf16
    sparse_encoding: str = "linear"   # how depths are written into S (see probemde_core.model.sparse)
    seed: int = 0
    max_frames: int | None = None
    device: str = "auto"
    threads: int | None = None
    channels_last: bool = True        # train in the channels_last layout: faster on a CPU (docs/BENCHMARKS.md);
                                      # equal up to rounding
    only: tuple[str, ...] | None = None   # train just these of the run's models (e.g. one per core or machine);
                                          # the ensemble index is written by a run that covers all of them
    save_every_s: float = 600.0       # also write the resumable state within an epoch this often (s of training;
                                      # 0: after epochs only), so a killed long epoch loses at most this much

    def run_key(self) -> dict:
        """What must match to resume a model's state (epochs, device and member count may change)."""
        d = asdict(self)
        for k in ("epochs", "device", "members", "rgb_only", "threads", "calibrate", "only", "channels_last",
                  "save_every_s"):
            d.pop(k)
        d["resolution"] = list(self.resolution)
        return d

    def unet_options(self, heteroscedastic: bool) -> dict:
        """DepthUNet keyword arguments of a member (``heteroscedastic``) or of the RGB-only model."""
        return {"convs_per_stage": self.convs_per_stage, "log_variance_head": heteroscedastic,
                "log_variance_context": heteroscedastic and self.variance_head == "context"}


def load_profile(name: str) -> dict:
    """config/profiles/<name>.yaml as a dict; ProbeMDEError for an unknown profile."""
    if name not in PROFILES:
        raise ProbeMDEError(f"unknown profile '{name}' (expected one of {', '.join(PROFILES)})")
    return load_yaml(f"profiles/{name}.yaml")


TOUCH_NOISE_KEYS = ("bias_m", "std_m", "slip_probability", "slip_std_m")


def load_touch_noise(name: str | None) -> dict:
    """config/<name> as a touch-noise model (bias_m, std_m, slip_probability, slip_std_m); {} for None."""
    if not name:
        return {}
    model = load_yaml(str(name))
    missing = [k for k in TOUCH_NOISE_KEYS if k not in model]
    if missing or set(model) - set(TOUCH_NOISE_KEYS):
        raise ProbeMDEError(f"touch-noise config '{name}' must hold exactly {', '.join(TOUCH_NOISE_KEYS)}")
    try:
        out = {k: float(model[k]) for k in TOUCH_NOISE_KEYS}
    except (TypeError, ValueError):
        raise ProbeMDEError(f"touch-noise config '{name}': every value must be a number") from None
    if out["std_m"] < 0 or out["slip_std_m"] < 0 or not 0 <= out["slip_probability"] <= 1:
        raise ProbeMDEError(f"touch-noise config '{name}': spreads must be >= 0 and slip_probability in [0, 1]")
    return out


def settings_from_profile(name: str, reach_probability: float | None = None,
                          dense_cluster_probability: float | None = None, **overrides: Any) -> TrainSettings:
    """TrainSettings of a profile, with every non-None override applied (``reach_probability``: the share of
    sparse sets drawn where the arms reach, training.reach; ``dense_cluster_probability``: the share drawn as dense
    clusters, sparse.dense_cluster_indices; both into the density)."""
    p = load_profile(name)
    t = p["training"]
    res = p["resolution"]
    s = TrainSettings(
        profile=name, resolution=(int(res[0]), int(res[1])), widths=[int(w) for w in p["model"]["widths"]],
        sparse_channels=int(p["model"].get("sparse_channels", 16)),
        convs_per_stage=int(p["model"].get("convs_per_stage", 1)),
        heteroscedastic=bool(p["model"].get("heteroscedastic", False)),
        variance_head=str(p["model"].get("variance_head", "local")),
        calibrate=bool(t.get("calibrate_variance", False)), epochs=int(t["epochs"]),
        batch_size=int(t["batch_size"]), lr=float(t["lr"]), members=int(t["members"]),
        sets_per_image=int(t["sparse_sets_per_image"]), empty_sets=int(t.get("empty_sets", 1)),
        val_sets_per_image=int(t.get("val_sparse_sets_per_image", 4)), density=dict(t["sparse_density"]),
        stretch=dict(t.get("depth_stretch", {}) or {}), touch_noise=load_touch_noise(t.get("touch_noise")),
        precision=str(t.get("precision", "fp32")), seed=int(t.get("seed", 0)),
        sparse_encoding=str(p["model"].get("sparse_encoding", "linear")))
    s = replace(s, **{k: v for k, v in overrides.items() if v is not None})
    if reach_probability is not None:
        s = replace(s, density={**s.density, "reach_probability": float(reach_probability)})
    if dense_cluster_probability is not None:
        s = replace(s, density={**s.density, "dense_cluster_probability": float(dense_cluster_probability)})
    if not 0.0 <= float(s.density.get("dense_cluster_probability", 0.0)) <= 1.0:
        raise ProbeMDEError(f"the share of sparse sets drawn as dense clusters must be in [0, 1], got "
                            f"{s.density['dense_cluster_probability']}")
    if not 0.0 <= float(s.density.get("reach_probability", 0.0)) <= 1.0:
        raise ProbeMDEError(f"the share of sparse sets drawn where the arms reach must be in [0, 1], got "
                            f"{s.density['reach_probability']}")
    if len(s.widths) not in STAGES or min(s.widths) < 1:
        raise ProbeMDEError(f"model widths must be {' or '.join(map(str, STAGES))} positive channel counts (one per "
                            f"encoder stage), got {s.widths}")
    multiple = 2 ** len(s.widths)
    if s.resolution[0] % multiple or s.resolution[1] % multiple:
        raise ProbeMDEError(f"resolution {s.resolution[0]}x{s.resolution[1]} must be a multiple of {multiple} "
                            f"({len(s.widths)} poolings)")
    if s.sparse_encoding not in ("linear", "log"):
        raise ProbeMDEError(f"sparse depth encoding must be linear or log, got '{s.sparse_encoding}'")
    if s.variance_head not in VARIANCE_HEADS:
        raise ProbeMDEError(f"variance head must be one of {', '.join(VARIANCE_HEADS)}, got '{s.variance_head}'")
    if s.heads_on and not s.heteroscedastic:
        raise ProbeMDEError(f"--heads-on trains variance heads, but profile '{name}' has no heteroscedastic: true")
    if s.precision not in TRAINING_PRECISIONS:
        raise ProbeMDEError(f"training precision must be one of {', '.join(TRAINING_PRECISIONS)}, got "
                            f"'{s.precision}'")
    return s
