"""The paper's sparse-conditioned U-Net (Fig. 2): RGB + sparse-depth map S -> log-depth (log metres).

    S (B,1,H,W) --conv--> lifted S (16 ch) --+-- concat RGB (normalised inside) --> encoder
    encoder: N x (conv 3x3, ReLU, max-pool 2)  -> H/2^N x W/2^N with widths[-1] channels (N = 3, 256 at `paper`)
    decoder: N x (transposed conv 2x2 stride 2, concat skip, conv 3x3 + ReLU)   -> H x W
    head:    concat lifted S again, final conv 3x3 -> log depth
    (optional, beyond the paper) a variance head, conv 3x3 + ReLU + conv 3x3 on the same features, detached
    -> log variance of ln depth (heteroscedastic members, as in deep ensembles); detached, so the depth path
    trains exactly as the paper's network and a trained paper ensemble can get heads without changing its depth.
    Its ``context`` form also sees the coarser decoder stages (upsampled) and where the touches are (is one
    within 1/32, 1/12, 1/5 of the image width), through one more, dilated, conv: a wider view of what makes
    an error large

Widths come from the profile (``widths``: channels of the encoder stages; the paper has three, a fourth
(beyond the paper) keeps the receptive field's share of the image at twice the resolution). Inputs: ``rgb``
float in [0, 1] (B, 3, H, W) and ``sparse`` (B, 1, H, W) encoded as in :mod:`probemde_core.model.sparse`.
H and W must be multiples of 2^N. Stage i (1 = full resolution) has layers enc{i}, up{i}, dec{i}; a three-stage
network has exactly the paper's layers and names.
"""
from __future__ import annotations

from typing import Any, Sequence

import torch
from torch import nn
from torch.nn import functional as F

from . import STAGES
from ..validation import check_int, shown

#: Range the log-variance head's output is clamped to: ln-depth std from 0.03 % to 740 %.
LOG_VARIANCE_RANGE = (-16.0, 4.0)
#: Initial log variance of the optional head: std of ln depth ~0.14 (about the untrained error).
INIT_LOG_VARIANCE = -4.0

#: Radii, as fractions of the image width, at which the context variance head is told whether a touch is near.
TOUCH_RADII_FRAC = (1 / 32, 1 / 12, 1 / 5)

#: Per-channel RGB statistics used to normalise the image inside the model (buffers, overwritten
#: by the training data's statistics when a model is trained).
DEFAULT_RGB_MEAN = (0.5, 0.5, 0.5)
DEFAULT_RGB_STD = (0.25, 0.25, 0.25)


class DepthUNet(nn.Module):
    """Sparse-conditioned U-Net predicting log-depth in log metres."""

    def __init__(self, widths: Sequence[int] = (64, 128, 256), sparse_channels: int = 16,
                 init_log_depth: float = 0.0, convs_per_stage: int = 1, log_variance_head: bool = False,
                 log_variance_context: bool = False) -> None:
        super().__init__()
        self.has_log_variance = bool(log_variance_head)
        self.log_variance_context = bool(log_variance_context) and self.has_log_variance
        if int(convs_per_stage) < 1:
            raise ValueError(f"convs_per_stage must be >= 1, got {convs_per_stage}")
        self.convs_per_stage = int(convs_per_stage)
        if len(widths) not in STAGES or any(int(w) <= 0 for w in widths):
            raise ValueError(f"widths must be {' or '.join(map(str, STAGES))} positive channel counts, got "
                             f"{list(widths)}")
        self.widths = tuple(int(w) for w in widths)
        w1, w2 = self.widths[:2]
        self.sparse_channels = int(sparse_channels)
        self.register_buffer("rgb_mean", torch.tensor(DEFAULT_RGB_MEAN).view(1, 3, 1, 1))
        self.register_buffer("rgb_std", torch.tensor(DEFAULT_RGB_STD).view(1, 3, 1, 1))
        c = self.sparse_channels
        self.lift = nn.Conv2d(1, c, 3, padding=1)
        n = len(self.widths)
        # registered in the paper network's order: enc1..encN, then upN, decN, ..., up1, dec1
        for i, (w_in, w) in enumerate(zip((3 + c,) + self.widths[:-1], self.widths), start=1):
            setattr(self, f"enc{i}", nn.Conv2d(w_in, w, 3, padding=1))
        for i in range(n, 0, -1):
            w, w_out = self.widths[i - 1], self.widths[max(i - 2, 0)]
            setattr(self, f"up{i}", nn.ConvTranspose2d(w, w, 2, stride=2))
            setattr(self, f"dec{i}", nn.Conv2d(w + w, w_out, 3, padding=1))
        self.head = nn.Conv2d(w1 + c, 1, 3, padding=1)
        # optional extra conv + ReLU per stage (the original U-Net has two): name_2, name_3, ...
        stages = [(f"enc{i}", w) for i, w in enumerate(self.widths, start=1)] + \
                 [(f"dec{i}", self.widths[max(i - 2, 0)]) for i in range(n, 0, -1)]
        for name, width in stages:
            for j in range(2, self.convs_per_stage + 1):
                setattr(self, f"{name}_{j}", nn.Conv2d(width, width, 3, padding=1))
        if self.has_log_variance:        # created last: the depth path's initialisation is the paper network's
            extra = w1 + w2 + len(TOUCH_RADII_FRAC) if self.log_variance_context else 0
            self.log_variance_hidden = nn.Conv2d(w1 + c + extra, w1, 3, padding=1)
            if self.log_variance_context:
                self.log_variance_hidden2 = nn.Conv2d(w1, w1, 3, padding=2, dilation=2)
            self.log_variance = nn.Conv2d(w1, 1, 3, padding=1)
        with torch.no_grad():
            self.head.bias.fill_(float(init_log_depth))
            if self.has_log_variance:
                self.log_variance.weight.mul_(0.1)
                self.log_variance.bias.fill_(INIT_LOG_VARIANCE)

    def _stage(self, name: str, x: torch.Tensor) -> torch.Tensor:
        x = F.relu(getattr(self, name)(x))
        for j in range(2, self.convs_per_stage + 1):
            x = F.relu(getattr(self, f"{name}_{j}")(x))
        return x

    def _cat(self, *parts: torch.Tensor) -> torch.Tensor:
        return torch.cat(parts, dim=1)

    def _normalise(self, rgb: torch.Tensor) -> torch.Tensor:
        return (rgb - self.rgb_mean) / self.rgb_std

    def _lift(self, sparse: torch.Tensor) -> torch.Tensor:
        # float32 even under bf16 autocast: bf16 would round log-encoded touches by up to 3 %
        with torch.autocast(device_type=sparse.device.type, enabled=False):
            return self.lift(_full(sparse))

    def _body(self, rgb: torch.Tensor, sparse: torch.Tensor,
              with_log_variance: bool = False) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        _check_size(rgb, sparse, 2 ** len(self.widths))
        x = self._normalise(rgb)
        s = self._lift(sparse)
        skips = [self._stage("enc1", self._cat(x, s))]                     # H
        for i in range(2, len(self.widths) + 1):                             # H/2, H/4, ...
            skips.append(self._stage(f"enc{i}", F.max_pool2d(skips[-1], 2)))
        d = F.max_pool2d(skips[-1], 2)                                       # H/2^N, widths[-1] channels
        decoded = {}
        for i in range(len(self.widths), 0, -1):                             # ..., H/2, H
            d = decoded[i] = self._stage(f"dec{i}", self._cat(getattr(self, f"up{i}")(d), skips[i - 1]))
        d1, d2, d3 = decoded[1], decoded[2], decoded[3]
        h = self._cat(d1, s)
        # the 1-channel head always runs in float32: bf16 log-depth would quantise depth by ~1.6 %
        with torch.autocast(device_type=h.device.type, enabled=False):
            h = _full(h)
            if not with_log_variance:
                return self.head(h)
            if not self.has_log_variance:
                raise ValueError("this network has no log-variance head (trained without heteroscedastic: true)")
            v = h.detach()
            if self.log_variance_context:
                up = [F.interpolate(_full(x.detach()), size=v.shape[-2:], mode="bilinear", align_corners=False)
                      for x in (d2, d3)]
                v = self._cat(v, *up, self._touch_near(sparse))      # one copy, not one per part
            hidden = F.relu(self.log_variance_hidden(v))
            if self.log_variance_context:
                hidden = F.relu(self.log_variance_hidden2(hidden))
            return self.head(h), self.log_variance(hidden).clamp(*LOG_VARIANCE_RANGE)

    def _touch_near(self, sparse: torch.Tensor) -> torch.Tensor:
        """(B, len(TOUCH_RADII_FRAC), H, W): 1 where a touch lies within each radius (square), else 0."""
        touched = (_full(sparse) >= 0).to(torch.float32)
        radii_px = [max(1, round(f * sparse.shape[-1])) for f in TOUCH_RADII_FRAC]
        # a square max filter is a row filter then a column filter: the same map at O(r) instead of O(r^2)
        return torch.cat([F.max_pool2d(F.max_pool2d(touched, (1, 2 * r + 1), stride=1, padding=(0, r)),
                                       (2 * r + 1, 1), stride=1, padding=(r, 0)) for r in radii_px], 1)

    def forward(self, rgb: torch.Tensor, sparse: torch.Tensor,
                with_log_variance: bool = False) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        """(B, 3, H, W) rgb in [0, 1] and (B, 1, H, W) S -> (B, 1, H, W) log-depth (log metres).

        ``with_log_variance``: also the (B, 1, H, W) predicted variance of ln depth, as its log.
        """
        return self._body(rgb, sparse, with_log_variance)

    def variance_head_parameters(self) -> list[str]:
        """Names of the parameters of the variance head (empty without one)."""
        return [n for n, _ in self.named_parameters() if n.startswith("log_variance")]

    def conv_names(self) -> list[str]:
        """Names of every (non-transposed) conv layer."""
        return [n for n, m in self.named_children() if type(m) is nn.Conv2d]

    def architecture(self) -> dict:
        """What a checkpoint records to rebuild this network."""
        arch = {"name": "DepthUNet", "widths": list(self.widths), "sparse_channels": self.sparse_channels,
                "convs_per_stage": self.convs_per_stage}
        if self.has_log_variance:
            arch["log_variance_head"] = True
        if self.log_variance_context:
            arch["log_variance_context"] = True
        return arch


def _full(x: torch.Tensor) -> torch.Tensor:
    """Half-precision activations back to float32 (float64 stays float64)."""
    return x.float() if x.dtype in (torch.bfloat16, torch.float16) else x


def _check_size(rgb: torch.Tensor, sparse: torch.Tensor, multiple: int = 8) -> None:
    if rgb.ndim != 4 or rgb.shape[1] != 3:
        raise ValueError(f"rgb must be (B, 3, H, W), got {tuple(rgb.shape)}")
    if sparse.shape != (rgb.shape[0], 1, *rgb.shape[2:]):
        raise ValueError(f"sparse map must be (B, 1, H, W) = {(rgb.shape[0], 1, *rgb.shape[2:])}, "
                         f"got {tuple(sparse.shape)}")
    if rgb.shape[2] % multiple or rgb.shape[3] % multiple:
        raise ValueError(f"image size {rgb.shape[3]}x{rgb.shape[2]} must be a multiple of {multiple} "
                         f"({multiple.bit_length() - 1} 2x poolings)")


#: the largest sizes an architecture may name (channel widths, sparse-lift channels, convolutions per stage): far
#: beyond any trained profile, small enough that building one never asks for more than a few GB
ARCHITECTURE_LIMITS = {"widths": 4096, "sparse_channels": 1024, "convs_per_stage": 16}


def check_architecture(architecture: Any) -> None:
    """ValueError naming the key when ``architecture`` is no :meth:`DepthUNet.architecture` record: a dict with
    name DepthUNet, widths a list of STAGES positive ints, the sizes within ARCHITECTURE_LIMITS, booleans flags."""
    if not isinstance(architecture, dict):
        raise ValueError(f"architecture must be a JSON object, got {shown(architecture)}")
    if architecture.get("name") != "DepthUNet":
        raise ValueError(f"unknown architecture '{shown(architecture.get('name'))}'")
    widths = architecture.get("widths")
    if not isinstance(widths, list) or len(widths) not in STAGES:
        raise ValueError(f"'widths' must be a list of {' or '.join(map(str, STAGES))} channel counts, "
                         f"got {shown(widths)}")
    for w in widths:
        check_int(w, "'widths' entry", 1, ARCHITECTURE_LIMITS["widths"])
    for key in ("sparse_channels", "convs_per_stage"):
        if key in architecture:
            check_int(architecture[key], f"'{key}'", 1, ARCHITECTURE_LIMITS[key])
    for key in ("log_variance_head", "log_variance_context"):
        if not isinstance(architecture.get(key, False), bool):
            raise ValueError(f"'{key}' must be true or false, got {shown(architecture[key])}")


def build_unet(architecture: dict) -> DepthUNet:
    """Rebuild a network from :meth:`DepthUNet.architecture` (checked by check_architecture first)."""
    check_architecture(architecture)
    return DepthUNet(architecture["widths"], architecture.get("sparse_channels", 16),
                     convs_per_stage=architecture.get("convs_per_stage", 1),
                     log_variance_head=bool(architecture.get("log_variance_head", False)),
                     log_variance_context=bool(architecture.get("log_variance_context", False)))


def count_parameters(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
