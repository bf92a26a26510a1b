"""Training settings: the run definition loaded from a config profile plus command-line overrides."""
from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import Any

from ..config import load_yaml
from ..errors import ProbeMDEError

PROFILES = ("cpu", "paper")
#: Seed offsets of the fixed sparse sets: training sets seed + 2000, validation sets seed + 3000.
TRAIN_SETS_SEED_OFFSET, VAL_SETS_SEED_OFFSET = 2000, 3000


@dataclass
class TrainSettings:
    """Everything that defines a training run (a profile plus command-line overrides)."""

    profile: str
    resolution: tuple[int, int]
    widths: list[int]
    sparse_channels: int = 16
    convs_per_stage: int = 1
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
    precision: str = "fp32"           # training autocast: fp32 or bf16
    sparse_encoding: str = "linear"   # how depths are written into S (see probemde_core.sparse)
    seed: int = 0
    max_frames: int | None = None
    device: str = "auto"
    threads: int | None = None

    def run_key(self) -> dict:
        """What must match to resume a model's state (epochs, device and member count may change)."""
        d = asdict(self)
        for k in ("epochs", "device", "members", "rgb_only", "threads"):
            d.pop(k)
        d["resolution"] = list(self.resolution)
        return d


def load_profile(name: str) -> dict:
    """config/profiles/<name>.yaml as a dict; ProbeMDEError for an unknown profile."""
    if name not in PROFILES:
        raise ProbeMDEError(f"unknown profile '{name}' (expected one of {', '.join(PROFILES)})")
    return load_yaml(f"profiles/{name}.yaml")


def settings_from_profile(name: str, **overrides: Any) -> TrainSettings:
    """TrainSettings of a profile, with every non-None override applied."""
    p = load_profile(name)
    t = p["training"]
    res = p["resolution"]
    s = TrainSettings(
        profile=name, resolution=(int(res[0]), int(res[1])), widths=[int(w) for w in p["model"]["widths"]],
        sparse_channels=int(p["model"].get("sparse_channels", 16)),
        convs_per_stage=int(p["model"].get("convs_per_stage", 1)), epochs=int(t["epochs"]),
        batch_size=int(t["batch_size"]), lr=float(t["lr"]), members=int(t["members"]),
        sets_per_image=int(t["sparse_sets_per_image"]), empty_sets=int(t.get("empty_sets", 1)),
        val_sets_per_image=int(t.get("val_sparse_sets_per_image", 4)), density=dict(t["sparse_density"]),
        stretch=dict(t.get("depth_stretch", {}) or {}),
        precision=str(t.get("precision", "fp32")), seed=int(t.get("seed", 0)),
        sparse_encoding=str(p["model"].get("sparse_encoding", "linear")))
    s = replace(s, **{k: v for k, v in overrides.items() if v is not None})
    if s.resolution[0] % 8 or s.resolution[1] % 8:
        raise ProbeMDEError(f"resolution {s.resolution[0]}x{s.resolution[1]} must be a multiple of 8 (3 poolings)")
    if s.sparse_encoding not in ("linear", "log"):
        raise ProbeMDEError(f"sparse depth encoding must be linear or log, got '{s.sparse_encoding}'")
    if s.precision not in ("fp32", "bf16"):
        raise ProbeMDEError(f"training precision must be fp32 or bf16, got '{s.precision}'")
    return s
