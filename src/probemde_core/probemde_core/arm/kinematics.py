"""Batched forward kinematics, actuator-space Jacobian and damped-least-squares IK of the arm, on the URDF
chain loaded by pytorch-kinematics.

pytorch-kinematics does not honour <mimic>, so the map from the 4 actuators (see ``arcs``) to the URDF's
joint vector is explicit here (``actuators_to_joints``) together with its derivative; the actuator-space
Jacobian is the chain's geometric Jacobian times that derivative (chain rule).
"""
from __future__ import annotations

import copy
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import pytorch_kinematics as pk
import torch

from ..errors import ProbeMDEError
from .arcs import N_ACTUATORS
from .arm_config import ArmConfig, TubeConfig
from .urdf import CAMERA_LINK, base_link, generate_urdf, joint_names, tip_link, urdf_missing, urdf_path

DTYPE = torch.float64


def _tube_joints(theta_rel: torch.Tensor, ext: torch.Tensor, tube: TubeConfig, kappa_scale: float):
    """Joint values (B, 3 + 2N) of one tube and their derivative w.r.t. its extension (B, 3 + 2N)."""
    n, lc = tube.segments, tube.curved_length_m
    kappa = tube.curvature_per_m * kappa_scale
    straight = torch.clamp(ext - lc, min=0.0)
    curved = torch.minimum(ext, torch.full_like(ext, lc))
    d_straight = (ext >= lc).to(ext.dtype)
    d_curved = 1.0 - d_straight
    half = kappa * curved / (2 * n)                     # half the bend of one sub-arc
    if kappa == 0:
        chord, d_chord = curved / n, d_curved / n
    else:
        chord = 2.0 * torch.sin(half) / kappa
        d_chord = torch.cos(half) / n * d_curved
    d_half = kappa / (2 * n) * d_curved
    vals = [theta_rel, straight, half]
    ders = [torch.zeros_like(ext), d_straight, d_half]
    for k in range(1, n + 1):
        last = k == n
        vals += [chord, half if last else 2 * half]
        ders += [d_chord, d_half if last else 2 * d_half]
    return torch.stack(vals, dim=1), torch.stack(ders, dim=1)


def actuators_to_joints(actuators: torch.Tensor, cfg: ArmConfig, curvature_scale=(1.0, 1.0),
                        with_derivative: bool = False):
    """Joint vector (B, n) in ``urdf.joint_names`` order for actuators (B, 4); optionally dq/da (B, n, 4).

    Joints per tube: rotation (outer: absolute; inner: relative to the outer tube), straight translation,
    then bend/chord joints of the arc (see urdf.py).
    """
    a = actuators.reshape(-1, N_ACTUATORS)
    qo, do = _tube_joints(a[:, 0], a[:, 1], cfg.outer, curvature_scale[0])
    qi, di = _tube_joints(a[:, 2] - a[:, 0], a[:, 3], cfg.inner, curvature_scale[1])
    q = torch.cat([qo, qi], dim=1)
    if not with_derivative:
        return q
    no, ni = qo.shape[1], qi.shape[1]
    M = torch.zeros(len(a), no + ni, N_ACTUATORS, dtype=a.dtype)
    M[:, 0, 0] = 1.0
    M[:, :no, 1] = do
    M[:, no, 0] = -1.0
    M[:, no, 2] = 1.0
    M[:, no:, 3] = di
    return q, M


@dataclass
class IKResult:
    """Solutions (N, 4) with NaN rows where ``success`` is False; final tip error (N,) in metres."""

    actuators: np.ndarray
    success: np.ndarray
    error_m: np.ndarray


def serial_chain(urdf: bytes, end_link: str, root_link: str) -> pk.SerialChain:
    """pytorch_kinematics' SerialChain root_link -> end_link of a URDF, built without its quadratic copy.

    SerialChain deep-copies each ancestor frame with its whole subtree, then replaces the copy's children: for
    our arms that was most of a session's start-up. The frames of the chain
    built here are private, so each one copies without its children (link and joint still deep-copied); the
    result is the same chain.
    """
    tree = pk.build_chain_from_urdf(urdf)

    def without_children(frame, memo):
        return pk.frame.Frame(frame.name, copy.deepcopy(frame.link, memo), copy.deepcopy(frame.joint, memo))

    stack = [tree._root]
    while stack:
        frame = stack.pop()
        frame.__deepcopy__ = lambda memo, f=frame: without_children(f, memo)   # copy.deepcopy looks it up here
        stack.extend(frame.children)
    return pk.SerialChain(tree, end_link, root_link)


class ArmKinematics:
    """One arm's URDF chain (camera_optical -> [prefix]probe_tip) with actuator-space FK, Jacobian and IK."""

    def __init__(self, cfg: ArmConfig):
        self.cfg = cfg
        path = urdf_path(cfg)
        try:
            data = path.read_bytes()
        except OSError:
            raise ProbeMDEError(urdf_missing(cfg)) from None
        if data.decode("utf-8", "replace") != generate_urdf(cfg):
            raise ProbeMDEError(f"arm URDF '{path}' does not match {cfg.source}; regenerate it with "
                                "python -m probemde_core.arm")
        tip, base, p = tip_link(cfg), base_link(cfg), cfg.link_prefix
        self.chain = serial_chain(data, tip, CAMERA_LINK).to(dtype=DTYPE)
        names = self.chain.get_joint_parameter_names()
        ours = joint_names(cfg)
        if sorted(names) != sorted(ours):
            raise ProbeMDEError(f"arm URDF '{path}' does not match {cfg.source} (different joints); "
                                "regenerate it with python -m probemde_core.arm")
        self._perm = torch.tensor([ours.index(n) for n in names])
        self._tip = self.chain.frame_to_idx[tip]
        frame_names = [self.chain.idx_to_frame[i] for i in range(len(self.chain.idx_to_frame))]
        #: link names of the backbone points, channel exit to probe tip (with the arm's link prefix)
        self.backbone_names = [n for n in frame_names
                               if n == base or n == f"{p}channel_exit" or n.endswith("_link") or n.endswith("_tip")]
        self._backbone = [self.chain.frame_to_idx[n] for n in self.backbone_names]
        o, i = cfg.outer, cfg.inner
        self.lower = torch.tensor([o.rotation_limits_rad[0], o.extension_limits_m[0],
                                   i.rotation_limits_rad[0], i.extension_limits_m[0]], dtype=DTYPE)
        self.upper = torch.tensor([o.rotation_limits_rad[1], o.extension_limits_m[1],
                                   i.rotation_limits_rad[1], i.extension_limits_m[1]], dtype=DTYPE)
        L = cfg.ik.length_scale_m
        self._scale = torch.tensor([1.0, L, 1.0, L], dtype=DTYPE)

    # ------------------------------------------------------------------ forward
    def joints(self, actuators, curvature_scale=(1.0, 1.0)) -> torch.Tensor:
        """Joint vector (B, n) in the chain's own order."""
        q = actuators_to_joints(torch.as_tensor(actuators, dtype=DTYPE), self.cfg, curvature_scale)
        return q[:, self._perm]

    def frames(self, actuators, curvature_scale=(1.0, 1.0)) -> torch.Tensor:
        """All link transforms (F, B, 4, 4) in camera_optical."""
        return self.chain.forward_kinematics_tensor(self.joints(actuators, curvature_scale))

    def forward(self, actuators, curvature_scale=(1.0, 1.0)) -> torch.Tensor:
        """Probe-tip positions (B, 3) in camera_optical, metres."""
        return self.frames(actuators, curvature_scale)[self._tip, :, :3, 3]

    def backbone(self, actuators, curvature_scale=(1.0, 1.0)) -> torch.Tensor:
        """Backbone points (B, P, 3) from the channel exit to the probe tip (for drawing and clearance)."""
        T = self.frames(actuators, curvature_scale)[self._backbone, :, :3, 3]
        return T.permute(1, 0, 2)

    def tip_and_jacobian(self, actuators) -> tuple[torch.Tensor, torch.Tensor]:
        """Tip positions (B, 3) and the actuator-space position Jacobian d tip / d a (B, 3, 4)."""
        a = torch.as_tensor(actuators, dtype=DTYPE).reshape(-1, N_ACTUATORS)
        q, M = actuators_to_joints(a, self.cfg, with_derivative=True)
        q, M = q[:, self._perm], M[:, self._perm]
        T = self.chain.forward_kinematics_tensor(q)
        J = self.chain.jacobian_tensor(q, all_transforms=T)[:, :3, :]
        return T[self._tip, :, :3, 3], J @ M

    def within_limits(self, actuators, tol: float = 1e-12) -> np.ndarray:
        """Boolean (B,) mask of actuator vectors inside the joint limits."""
        a = torch.as_tensor(actuators, dtype=DTYPE).reshape(-1, N_ACTUATORS)
        return ((a >= self.lower - tol) & (a <= self.upper + tol)).all(dim=1).numpy()

    # ------------------------------------------------------------------ inverse
    def limit_gradient(self, a: torch.Tensor) -> torch.Tensor:
        """Gradient (B, 4), in scaled actuator units, of a joint-limit cost: squared distance from mid-range."""
        mid, half = 0.5 * (self.lower + self.upper), 0.5 * (self.upper - self.lower)
        return 2.0 * (a - mid) / half ** 2 * self._scale

    def solve(self, targets, seeds, nullspace_gain: float = 0.0) -> IKResult:
        """Damped least squares from each seed (N, K, 4) or (N, 4), inside the limits; best seed per target.

        A target counts as solved only if the tip lands within ``ik.tolerance_m``; otherwise its row is
        NaN and success False, so an unreachable target never yields a plausible-looking wrong answer.
        ``nullspace_gain`` > 0 also moves along the arm's 1-D self-motion (4 actuators, 3-D tip), away
        from the joint limits, without moving the tip (gradient projection), so traces last longer.
        """
        ik = self.cfg.ik
        tgt = torch.as_tensor(np.asarray(targets, dtype=np.float64)).reshape(-1, 3)
        s = torch.as_tensor(np.asarray(seeds, dtype=np.float64))
        if s.ndim == 2:
            s = s[:, None, :]
        n, k = s.shape[0], s.shape[1]
        if n != len(tgt):
            raise ValueError(f"{len(tgt)} targets but {n} seed rows")
        a = torch.clamp(s.reshape(-1, N_ACTUATORS), self.lower, self.upper)
        t = tgt.repeat_interleave(k, dim=0)
        lam2 = ik.damping_m ** 2
        eye = torch.eye(3, dtype=DTYPE)
        err = torch.full((len(a),), np.inf, dtype=DTYPE)
        active = torch.ones(len(a), dtype=torch.bool)
        for _ in range(ik.iterations):
            idx = active.nonzero().squeeze(1)
            if len(idx) == 0:
                break
            p, J = self.tip_and_jacobian(a[idx])
            e = t[idx] - p
            en = torch.linalg.vector_norm(e, dim=1)
            err[idx] = en
            done = en < ik.tolerance_m
            active[idx[done]] = False
            go = ~done
            if not go.any():
                break
            idx, e, J = idx[go], e[go], J[go] * self._scale
            # damping fades as the error shrinks, so DLS is robust far away and exact close in
            lam = lam2 * torch.clamp(en[go] / 0.005, 0.05, 1.0) ** 2
            JJt = J @ J.transpose(1, 2) + lam[:, None, None] * eye
            Jt = J.transpose(1, 2)
            dx = (Jt @ torch.linalg.solve(JJt, e[:, :, None])).squeeze(2)
            if nullspace_gain > 0:
                g = self.limit_gradient(a[idx])[:, :, None]
                dx = dx - nullspace_gain * (g - Jt @ torch.linalg.solve(JJt, J @ g)).squeeze(2)
            norm = torch.linalg.vector_norm(dx, dim=1, keepdim=True)
            dx = dx * torch.clamp(0.3 / (norm + 1e-12), max=1.0)
            a[idx] = torch.clamp(a[idx] + dx * self._scale, self.lower, self.upper)
        if active.any():
            idx = active.nonzero().squeeze(1)
            err[idx] = torch.linalg.vector_norm(t[idx] - self.forward(a[idx]), dim=1)
        err = err.reshape(n, k)
        best = torch.argmin(err, dim=1)
        sol = a.reshape(n, k, N_ACTUATORS)[torch.arange(n), best].numpy().copy()
        e_best = err[torch.arange(n), best].numpy()
        ok = e_best < ik.tolerance_m
        sol[~ok] = np.nan
        return IKResult(sol, ok, e_best)


@lru_cache(maxsize=8)
def arm_kinematics(cfg: ArmConfig) -> ArmKinematics:
    """The kinematics of ``cfg``, built once per process (chain building is the slow part)."""
    return ArmKinematics(cfg)
