"""The MDE ensemble at inference: mean depth, variance U, U_total and dU_total/dS (paper, Uncertainty Quantification).

``Ensemble.load(path)`` reads an ensemble directory written by ``probemde train`` (``None`` = the
default shipped in ``probemde_core/weights/standard``, 128x128). ``predict(rgb, sparse_points)`` works at the
ensemble's resolution: an image of another size is resized to it (area filter when shrinking,
bilinear when enlarging) and each point's (u, v) is mapped with the same pixel-centre convention as
:meth:`PinholeCamera.scaled`, ``u' = (u + 0.5) * W_e / W - 0.5``; all outputs are (H_e, W_e).

Members run one after another (a grouped-convolution network and ``torch.func.vmap`` gave the same numbers
and were slower on a CPU: docs/BENCHMARKS.md, "Depth ensemble").
"""
from __future__ import annotations

import os
from contextlib import contextmanager, nullcontext
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np
import torch

from .calibration import check_scale, scale_for_touches
from ..camera import rescale_uv
from .checkpoint import load_checkpoint, read_checkpoint_config, read_ensemble_index
from ..errors import CheckpointError, ProbeMDEError
from .prediction import Prediction
from ..precision import resolve_precision
from .sparse import decode_log_depth, sparse_map
from .touch_correction import check_touch_correction, corrected_log_depth
from .unet import DepthUNet

#: The shipped ensemble loaded when none is named (also by the name 'default'): the 128x128 `standard` profile
#: (it beat the 64x64 `cpu` ensemble on held-out scenes: docs/MODEL_CARD.md).
DEFAULT_ENSEMBLE = "standard"
#: Where the shipped default ensemble lives (package data of probemde_core).
DEFAULT_WEIGHTS_DIR = Path(__file__).resolve().parents[1] / "weights" / DEFAULT_ENSEMBLE
#: Environment variable that overrides the default ensemble directory.
WEIGHTS_ENV = "PROBEMDE_WEIGHTS"
#: Inference precision used when none is asked for: 'auto', bf16 autocast where the hardware does bf16 natively
#: (probemde_core.precision), else fp32; the S lift and the output head stay float32 (docs/BENCHMARKS.md, "Depth
#: ensemble", measures what bf16 changes). Pass precision="fp32" for exact work (finite-difference checks).
DEFAULT_PRECISION = "auto"
#: On a CPU, members whose images are at least this many pixels on the short side run in channels_last memory
#: format, where the paper-size planning step measured faster so (docs/BENCHMARKS.md, "Planning step").
CHANNELS_LAST_FROM_PX = 256


def default_weights_dir() -> Path:
    """$PROBEMDE_WEIGHTS if set, else the package's shipped default (DEFAULT_WEIGHTS_DIR)."""
    env = os.environ.get(WEIGHTS_ENV)
    return Path(env) if env else DEFAULT_WEIGHTS_DIR


#: Ensembles shipped in the package, loadable by name (docs/MODEL_CARD.md): the default (`standard`, 128x128);
#: `standard_noise`, the default fine-tuned on touches with the arm's measured noise; `cpu`, the 64x64 one; the paper's recipe (K = 3, scale-invariant loss, U = the members' spread) at the cpu
#: profile's size, for the reproduction of Table I; and noise_aware, the cpu profile trained on touches with the
#: arm's measured noise. 'default' names DEFAULT_ENSEMBLE.
SHIPPED_ENSEMBLES = ("default", DEFAULT_ENSEMBLE, "standard_noise", "cpu", "cpu_si", "noise_aware")
#: The shipped ensemble for touches an arm measures (the session, `probemde benchmark --probe arm`, the exhaustive
#: replay): fine-tuned on touches with the simulated arm's measured noise, it beats the 64x64 noise_aware there
#: (docs/BENCHMARKS.md); the default stays the one for exact touches.
ARM_TOUCH_WEIGHTS = "standard_noise"


def arm_touch_weights() -> str:
    """The ensemble for arm touches when none is named: $PROBEMDE_WEIGHTS if set (the user's choice wins), else
    ARM_TOUCH_WEIGHTS."""
    return os.environ.get(WEIGHTS_ENV) or ARM_TOUCH_WEIGHTS


def resolve_ensemble_dir(path: str | os.PathLike | None) -> Path:
    """The directory of an ensemble given as a path, a SHIPPED_ENSEMBLES name or None (the default; CheckpointError
    if none is installed)."""
    if path is not None:
        p = Path(path)
        if str(path) in SHIPPED_ENSEMBLES and not p.exists():
            return DEFAULT_WEIGHTS_DIR if str(path) == "default" else DEFAULT_WEIGHTS_DIR.parent / str(path)
        return p
    d = default_weights_dir()
    if not (d / "ensemble.json").is_file():
        raise CheckpointError(
            f"no default ensemble is installed at '{d}'; train one with `probemde train --data DIR --out OUT` "
            f"and pass OUT (or set {WEIGHTS_ENV}=OUT)")
    return d


def ensemble_resolution(path: str | os.PathLike | None) -> tuple[int, int]:
    """(width, height) of an ensemble's grid (a path, a shipped name or None), read from its first member's config
    without loading the networks; CheckpointError if it is absent or broken."""
    d = resolve_ensemble_dir(path)
    w, h = read_checkpoint_config(d / read_ensemble_index(d)["members"][0])["resolution"]
    return int(w), int(h)


def prepare_rgb(rgb: np.ndarray, width: int, height: int) -> np.ndarray:
    """(H, W, 3) uint8 or float [0, 1] image -> float32 [0, 1] at width x height."""
    img = np.asarray(rgb)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"rgb must be an (H, W, 3) image, got shape {img.shape}")
    img = img.astype(np.float32) / 255.0 if img.dtype == np.uint8 else img.astype(np.float32)
    h, w = img.shape[:2]
    if (w, h) != (width, height):
        shrink = width < w and height < h
        img = cv2.resize(img, (width, height), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
    return img


def scale_points(points_uvd: np.ndarray, from_size: tuple[int, int], to_size: tuple[int, int]) -> np.ndarray:
    """Map (u, v, depth_m) points from an image of ``from_size`` (W, H) to ``to_size`` pixel coordinates."""
    pts = np.asarray(points_uvd, dtype=np.float64).reshape(-1, 3).copy()
    pts[:, :2] = rescale_uv(pts[:, :2], from_size, to_size)
    return pts


class _Runner:
    """Runs a list of same-architecture networks on one input, one after another."""

    def __init__(self, models: Sequence[DepthUNet]):
        self.models = list(models)

    def to(self, device: torch.device) -> "_Runner":
        for m in self.models:
            m.to(device)
        return self

    def __call__(self, rgb: torch.Tensor, s: torch.Tensor, with_log_variance: bool = False):
        """(B,3,H,W), (B,1,H,W) -> (K, B, H, W) log-depth, float32 (and the members' log variance of ln depth)."""
        if with_log_variance:
            pairs = [m(rgb, s, with_log_variance=True) for m in self.models]
            return _squeeze(torch.stack([p[0] for p in pairs])), _squeeze(torch.stack([p[1] for p in pairs]))
        return _squeeze(torch.stack([m(rgb, s) for m in self.models]))


def _squeeze(out: torch.Tensor) -> torch.Tensor:
    """(K, B, 1, H, W) -> (K, B, H, W), float32 unless float64."""
    return out[:, :, 0] if out.dtype == torch.float64 else out[:, :, 0].float()


#: what U is the variance of: 'depth' (the paper's U, m^2) or 'log_depth' (ln depth, unitless: a relative
#: uncertainty that does not grow with distance; an option for experiments, docs/BENCHMARKS.md)
UNCERTAINTIES = ("depth", "log_depth")


@contextmanager
def _without_onednn():
    """oneDNN off for the block, as it was after (the attribute: torch.backends.mkldnn.flags also sets oneDNN's TF32
    switch, which warns on every CPU build)."""
    before = torch.backends.mkldnn.enabled
    torch.backends.mkldnn.enabled = False
    try:
        yield
    finally:
        torch.backends.mkldnn.enabled = before


def _kernels_for(precision: str):
    """The context the networks run in for a resolved ``precision``: oneDNN off for 'portable' (ATen's own
    convolutions and MKL's GEMM, pinned by precision.PORTABLE_ENV), else torch's choice."""
    return _without_onednn() if precision == "portable" else nullcontext()


class Ensemble:
    """K depth networks trained alike from different seeds; their spread is the paper's uncertainty U.

    Heteroscedastic members (a log-variance head, beyond the paper) add their own predicted variance: U is then
    the deep-ensemble total, mean aleatoric + ensemble (epistemic) variance. ``variance_scale`` (from
    ``ensemble.json``, fitted on validation scenes by ``probemde train``, per number of touches; 1 if absent)
    multiplies U (calibration.scale_for_touches). ``touch_correction`` (from ``ensemble.json`` where it has one)
    moves each member toward the touches it was given (model.touch_correction).
    """

    def __init__(self, members: Sequence[DepthUNet], config: dict, device: str | torch.device = "cpu",
                 precision: str | None = None, uncertainty: str = "depth", variance_scale: float | dict | None = None, channels_last: bool | None = None,
                 touch_correction: dict | bool | None = None):
        """``channels_last``: run the members in that memory format (None: on a CPU from CHANNELS_LAST_FROM_PX).
        ``touch_correction``: a {"sigma_px", "prior_touches"} record, False for none, None for the config's."""
        if not members:
            raise ValueError("an ensemble needs at least one member")
        if uncertainty not in UNCERTAINTIES:
            raise ValueError(f"uncertainty must be one of {', '.join(UNCERTAINTIES)}, got '{uncertainty}'")
        self.uncertainty = uncertainty
        self.config = dict(config)
        self.device = torch.device(device)
        self.precision = resolve_precision(precision or DEFAULT_PRECISION, self.device)   # fp32, bf16, portable
        w, h = self.config["resolution"]
        self._resolution = (int(w), int(h))
        if channels_last is None:
            channels_last = self.device.type == "cpu" and min(self._resolution) >= CHANNELS_LAST_FROM_PX
        self.channels_last = bool(channels_last)
        fmt = torch.channels_last if self.channels_last else torch.contiguous_format
        self.members = [m.eval().requires_grad_(False).to(memory_format=fmt) for m in members]
        self.heteroscedastic = all(getattr(m, "has_log_variance", False) for m in self.members)
        scale = self.config.get("variance_scale", 1.0) if variance_scale is None else variance_scale
        try:
            self.variance_scale = check_scale(scale, "Ensemble")
        except ProbeMDEError as exc:
            raise ValueError(str(exc)) from None
        self._runner = _Runner(self.members).to(self.device)
        self.encoding = dict(self.config["depth_encoding"])
        record = self.config.get("touch_correction") if touch_correction is None else touch_correction or None
        try:
            self.touch_correction = check_touch_correction(record, "Ensemble")
        except ProbeMDEError as exc:
            raise ValueError(str(exc)) from None

    @classmethod
    def load(cls, path: str | os.PathLike | None = None, device: str | torch.device = "cpu",
             precision: str | None = None, uncertainty: str = "depth", variance_scale: float | dict | None = None, channels_last: bool | None = None,
             touch_correction: dict | bool | None = None) -> "Ensemble":
        """Load an ensemble directory (``None`` = the shipped default, or a name in SHIPPED_ENSEMBLES); CheckpointError
        if absent or broken.

        ``variance_scale``: override the index's fitted scale of U (1.0 = the raw variance); ``touch_correction``:
        override the index's (False: none)."""
        d = resolve_ensemble_dir(path)
        idx = read_ensemble_index(d)
        members, configs = [], []
        for i, stem in enumerate(idx["members"]):
            expect = {k: configs[0][k] for k in ("architecture", "resolution", "depth_encoding")} if configs else None
            model, cfg = load_checkpoint(d / stem, expect=expect)
            members.append(model)
            configs.append(cfg)
        try:
            scale = check_scale(idx.get("variance_scale", 1.0), f"ensemble index '{d / 'ensemble.json'}'")
            correction = check_touch_correction(idx.get("touch_correction"), f"ensemble index '{d / 'ensemble.json'}'")
        except ProbeMDEError as exc:
            raise CheckpointError(str(exc)) from None
        return cls(members, {**configs[0], "directory": str(d), "member_configs": configs, "variance_scale": scale,
                             "touch_correction": correction},
                   device=device, precision=precision, uncertainty=uncertainty,
                   variance_scale=variance_scale, channels_last=channels_last, touch_correction=touch_correction)

    @property
    def resolution(self) -> tuple[int, int]:
        """(width, height) of the images the networks take and of every output map."""
        return self._resolution

    @property
    def size(self) -> int:
        """Number of members K."""
        return len(self.members)

    def inputs(self, rgb: np.ndarray, sparse_points: np.ndarray | Sequence) -> tuple[np.ndarray, np.ndarray]:
        """The network inputs for one image: rgb (H, W, 3) float [0, 1] and S (H, W) at the ensemble resolution."""
        w, h = self.resolution
        img = np.asarray(rgb)
        pts = scale_points(np.asarray(sparse_points, dtype=np.float64).reshape(-1, 3),
                           (img.shape[1], img.shape[0]), (w, h)) if img.ndim == 3 else None
        img = prepare_rgb(img, w, h)
        return img, sparse_map(pts, w, h, self.encoding)

    def forward(self, rgb: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
        """Member depths (K, B, H, W) in metres for tensors rgb (B,3,H,W) [0, 1] and S (B,1,H,W)."""
        with _kernels_for(self.precision), torch.autocast(device_type=self.device.type, dtype=torch.bfloat16,
                                              enabled=self.precision == "bf16"):
            log_depth = self._runner(rgb, s)
        return torch.exp(self._corrected(log_depth, s))

    def _corrected(self, log_depth: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
        """Members' log depth (K, B, H, W) with the touch correction, where the ensemble has one."""
        if self.touch_correction is None:
            return log_depth
        s = s[:, 0].to(log_depth.dtype)
        return corrected_log_depth(log_depth, decode_log_depth(s, self.encoding), s != self.encoding["unobserved"],
                                   **self.touch_correction)

    def variances(self, rgb: torch.Tensor, s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Member depths (K, B, H, W) in metres, epistemic and aleatoric variance (B, H, W), both unscaled.

        Epistemic: the population variance of the members (the paper's U); aleatoric: the mean of the members'
        predicted variance (zero without log-variance heads). Units: m^2, or unitless for ``log_depth``."""
        return self._variances(rgb, s)[1:]

    def _variances(self, rgb: torch.Tensor, s: torch.Tensor):
        """:meth:`variances` after the networks' own log depths (K, B, H, W), before the touch correction."""
        with _kernels_for(self.precision), torch.autocast(device_type=self.device.type, dtype=torch.bfloat16,
                                              enabled=self.precision == "bf16"):
            out = self._runner(rgb, s, with_log_variance=self.heteroscedastic)
        network_log_depth, log_var = out if self.heteroscedastic else (out, None)
        log_depth = self._corrected(network_log_depth, s)
        members = torch.exp(log_depth)
        spread_of = members if self.uncertainty == "depth" else log_depth
        epistemic = spread_of.var(dim=0, unbiased=False)
        if log_var is None:
            return network_log_depth, members, epistemic, torch.zeros_like(epistemic)
        # a member's variance of ln depth as a depth variance (delta method: var d = d^2 var ln d)
        member_var = torch.exp(log_var) * (members * members if self.uncertainty == "depth" else 1.0)
        return network_log_depth, members, epistemic, member_var.mean(dim=0)

    def predict(self, rgb: np.ndarray, sparse_points: np.ndarray | Sequence = (), gradient: bool = True) -> Prediction:
        """Mean depth, variance U, U_total and dU_total/dS for one image and its touched points (u, v, depth_m)."""
        return self.predict_batch([rgb], [sparse_points], gradient=gradient)[0]

    def predict_batch(self, rgbs: Sequence[np.ndarray], sparse_points: Sequence,
                      gradient: bool = True) -> list[Prediction]:
        """:meth:`predict` for several images in one pass (each with its own sparse set)."""
        if len(rgbs) != len(sparse_points):
            raise ValueError(f"{len(rgbs)} images but {len(sparse_points)} sparse sets")
        pairs = [self.inputs(r, p) for r, p in zip(rgbs, sparse_points)]
        dtype = next(self.members[0].parameters()).dtype
        rgb_t = (torch.from_numpy(np.stack([p[0] for p in pairs])).permute(0, 3, 1, 2)
                 .to(self.device, dtype).contiguous())
        s_t = torch.from_numpy(np.stack([p[1] for p in pairs]))[:, None].to(self.device, dtype)
        with _kernels_for(self.precision), torch.enable_grad() if gradient else torch.no_grad():
            s_t.requires_grad_(gradient)
            network_log_depth, members, epistemic, aleatoric = self._variances(rgb_t, s_t)  # (K,B,H,W)x2, (B,H,W)x2
            touched = [int((p[1] != self.encoding["unobserved"]).sum()) for p in pairs]   # what the networks see
            scale = torch.from_numpy(scale_for_touches(self.variance_scale, touched))
            scale = scale.to(self.device, epistemic.dtype)[:, None, None]
            epistemic, aleatoric = epistemic * scale, aleatoric * scale
            variance = epistemic + aleatoric                        # m^2 (or unitless)
            u_total = variance.mean(dim=(1, 2))                     # (B,)
            grad = torch.autograd.grad(u_total.sum(), s_t)[0][:, 0] if gradient else torch.zeros_like(variance)
        mean = members.mean(dim=0)
        network = None if self.touch_correction is None else torch.exp(network_log_depth.detach()).mean(dim=0)
        out = []
        for b in range(len(pairs)):
            out.append(Prediction(depth=mean[b].detach().cpu().numpy().astype(np.float32),
                                  variance=variance[b].detach().cpu().numpy().astype(np.float32),
                                  u_total=float(u_total[b].detach()),
                                  gradient=grad[b].detach().cpu().numpy().astype(np.float32),
                                  members=members[:, b].detach().cpu().numpy().astype(np.float32),
                                  epistemic_variance=epistemic[b].detach().cpu().numpy().astype(np.float32),
                                  aleatoric_variance=aleatoric[b].detach().cpu().numpy().astype(np.float32),
                                  network_depth=None if network is None else
                                  network[b].cpu().numpy().astype(np.float32),
                                  rgb=np.asarray(rgbs[b]),   # what it was given, for planners that predict again
                                  sparse_points=np.asarray(sparse_points[b], dtype=np.float64).reshape(-1, 3)))
        return out


class RGBOnlyModel:
    """The paper's "No Sparse Ground-Truth" baseline: one network that never sees touched depths."""

    def __init__(self, model: DepthUNet, config: dict, device: str | torch.device = "cpu",
                 precision: str | None = None):
        self.model = model.eval().requires_grad_(False)
        self.config = dict(config)
        self.device = torch.device(device)
        self.model.to(self.device)
        self.precision = resolve_precision(precision or DEFAULT_PRECISION, self.device)
        w, h = self.config["resolution"]
        self._resolution = (int(w), int(h))

    @property
    def resolution(self) -> tuple[int, int]:
        return self._resolution

    def predict_depth(self, rgb: np.ndarray) -> np.ndarray:
        """(H_e, W_e) float32 depth in metres from the image alone (S all unobserved)."""
        return self.predict_depth_batch([rgb])[0]

    @torch.no_grad()
    def predict_depth_batch(self, rgbs: Sequence[np.ndarray]) -> np.ndarray:
        """(B, H_e, W_e) depths in metres for several images."""
        w, h = self.resolution
        x = torch.from_numpy(np.stack([prepare_rgb(r, w, h) for r in rgbs])).permute(0, 3, 1, 2).contiguous()
        s = torch.full((len(rgbs), 1, h, w), -1.0)
        with _kernels_for(self.precision), \
                torch.autocast(device_type=self.device.type, dtype=torch.bfloat16, enabled=self.precision == "bf16"):
            out = self.model(x.to(self.device), s.to(self.device))
        return torch.exp(out[:, 0].float()).cpu().numpy().astype(np.float32)


def load_rgb_only(path: str | os.PathLike | None = None, device: str | torch.device = "cpu",
                  precision: str | None = None) -> RGBOnlyModel:
    """Load the RGB-only baseline of an ensemble directory (``None`` = the shipped default)."""
    d = resolve_ensemble_dir(path)
    idx = read_ensemble_index(d)
    if not idx.get("rgb_only"):
        raise CheckpointError(f"ensemble '{d}' has no RGB-only model (trained with --no-rgb-only?)")
    model, cfg = load_checkpoint(d / idx["rgb_only"])
    return RGBOnlyModel(model, cfg, device=device, precision=precision)
