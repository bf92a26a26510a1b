"""A simulated arm under Cartesian position control, as a CRTK device exposes one (the simulated CRTK device's core).

The device takes tip setpoints in its base frame: ``move`` plans a joint-space move to a pose that puts the tip there
(at the joint speeds, played out control period by control period), ``servo`` follows a small step at once. It reports
what a real arm's controller reports: the tip from the nominal model of noisy encoder readings (``measured_tip_m``,
CRTK measured_cp) and the capacitance at the real tip (model errors as arm.probe.SimulatedArm's). It checks no
tissue: keeping the tubes safe is the driver's job (arm/crtk_probe.py), as it is with a real device.

Faults for tests of a driver: ``overshoot_m`` pushes every servo step this much further along its direction.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .contact import CapacitanceSensor
from .probe import SimulatedArm, nearest_turn
from .workspace import joint_seconds

#: workspace seeds tried for a move's inverse kinematics (besides the current pose)
MOVE_SEEDS = 8
#: poses along a move at which its tip path is measured (for the approach speed)
MOVE_NODES = 20
#: a move's pose is chosen by how far its tip can then go on along the goal's heading: steps of this length, at most
HEADING_STEP_M, HEADING_STEPS = 0.0005, 8
#: poses of a move between two at which its tips are computed (interpolated in between)
MOVE_FK_STRIDE = 10
#: a servo step's damped least squares: iterations at most, the tip error it stops at, its damping
SERVO_ITERATIONS = 4
SERVO_TOLERANCE_M = 1e-6
SERVO_DAMPING_M = 1e-4
#: how far from its limits (rotations rad, extensions m) a move's pose should keep each actuator
LIMIT_MARGIN = np.array([0.2, 0.002, 0.2, 0.002])


@dataclass(frozen=True)
class Rigid:
    """A rigid transform: ``to_parent(p) = rotation @ p + translation`` (metres)."""

    rotation: np.ndarray
    translation: np.ndarray

    @classmethod
    def from_xyz_quat(cls, values) -> Rigid:
        """From [x, y, z, qx, qy, qz, qw] (ROS order): the child frame's pose in the parent frame."""
        v = np.asarray(values, dtype=np.float64).reshape(-1)
        if v.shape != (7,) or not np.isfinite(v).all():
            raise ValueError(f"a pose is 7 finite numbers [x, y, z, qx, qy, qz, qw]; got {values!r}")
        q = v[3:]
        n = float(np.linalg.norm(q))
        if not 0.5 < n < 1.5:
            raise ValueError(f"the quaternion {q.tolist()} is not a rotation (norm {n:.3g}, expected 1)")
        x, y, z, w = q / n
        r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                      [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                      [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        return cls(r, v[:3].copy())

    def xyz_quat(self) -> list[float]:
        """[x, y, z, qx, qy, qz, qw] of this transform."""
        r = self.rotation
        w = 0.5 * np.sqrt(max(1.0 + np.trace(r), 1e-12))
        q = np.array([(r[2, 1] - r[1, 2]) / (4 * w), (r[0, 2] - r[2, 0]) / (4 * w), (r[1, 0] - r[0, 1]) / (4 * w), w])
        return [*self.translation.tolist(), *(q / np.linalg.norm(q)).tolist()]

    def to_parent(self, points: np.ndarray) -> np.ndarray:
        return np.asarray(points, dtype=np.float64) @ self.rotation.T + self.translation

    def to_child(self, points: np.ndarray) -> np.ndarray:
        return (np.asarray(points, dtype=np.float64) - self.translation) @ self.rotation


def heading_quaternion(heading: np.ndarray) -> list[float]:
    """[qx, qy, qz, qw] of the shortest rotation taking the z axis to ``heading`` (a pose whose z axis points
    there: how a CRTK setpoint says which way the tip should go on)."""
    h = np.asarray(heading, dtype=np.float64) / np.linalg.norm(heading)
    axis = np.cross([0.0, 0.0, 1.0], h)
    w = 1.0 + h[2]
    if w < 1e-9:                                    # opposite: half a turn about x
        return [1.0, 0.0, 0.0, 0.0]
    q = np.array([*axis, w])
    return (q / np.linalg.norm(q)).tolist()


def quaternion_heading(xyzw) -> np.ndarray:
    """The z axis of the rotation [qx, qy, qz, qw] (the heading of a pose)."""
    return Rigid.from_xyz_quat([0.0, 0.0, 0.0, *xyzw]).rotation[:, 2]


def nominal_camera_from_base(arm: SimulatedArm) -> Rigid:
    """The arm base's pose in camera_optical by the URDF (the arm config's channel exit; no rotation)."""
    return Rigid(np.eye(3), np.asarray(arm.cfg.endoscope.arm_base_xyz_m, dtype=np.float64))


class ServoArm:
    """One simulated arm driven by tip setpoints in its base frame; time advances by ``tick`` (one control period)."""

    def __init__(self, arm: SimulatedArm, scene, rng: np.random.Generator, overshoot_m: float = 0.0):
        self.arm, self.scene, self.rng = arm, scene, rng
        self.cfg = arm.cfg
        self.base = nominal_camera_from_base(arm)
        self.actuators = arm.home()
        self.sensor = CapacitanceSensor(self.cfg.sensor, rng)
        self.time_s = 0.0
        self.overshoot_m = float(overshoot_m)
        self.path: np.ndarray | None = None      # actuators still to play out of the current move
        self._measured = self._distance = None   # (pose, value) of the last reading and signed distance

    @property
    def moving(self) -> bool:
        return self.path is not None and len(self.path) > 0

    def tick(self, periods: int = 1) -> None:
        """``periods`` control periods: as many poses on of a move in progress."""
        for _ in range(periods):
            self.time_s += self.cfg.control_dt_s
            if self.moving:
                self._set(*self.path.pop())

    def hold(self) -> None:
        """Stop where the arm is (CRTK hold)."""
        self.path = None

    def _solve(self, target_base: np.ndarray, seeds: np.ndarray, heading_base: np.ndarray | None = None
               ) -> np.ndarray | None:
        """The actuators (4,) that put the nominal tip at ``target_base``; None if none. Of several, those whose tip
        can then go furthest along ``heading_base`` (a unit direction in the base frame; the tube's redundancy: some
        poses meet a joint limit within millimetres), then those clear of the joint limits, then the least motion."""
        target = self.base.to_parent(np.asarray(target_base, dtype=np.float64).reshape(1, 3))
        sol = self.arm.kin.solve(np.repeat(target, len(seeds), 0), seeds)
        ok = nearest_turn(self.actuators, sol.actuators[sol.success], self.arm.lower, self.arm.upper)
        ok = ok[np.isfinite(ok).all(1)]
        if not len(ok):
            return None
        margin = np.minimum(ok - self.arm.lower, self.arm.upper - ok) / LIMIT_MARGIN
        clear = (margin >= 1.0).all(axis=1)
        cost = joint_seconds(self.actuators[None], ok, self.cfg).sum(-1)
        ahead = np.zeros(len(ok))
        if heading_base is not None and len(ok) > 1:
            heading = self.base.rotation @ np.asarray(heading_base, dtype=np.float64)
            ahead = self._followed(ok, target[0], heading / np.linalg.norm(heading))
        return ok[np.lexsort((cost, ~clear, -ahead))[0]]

    def _followed(self, poses: np.ndarray, start: np.ndarray, heading: np.ndarray) -> np.ndarray:
        """How many of HEADING_STEPS steps of HEADING_STEP_M along ``heading`` (camera frame) from ``start`` each
        pose's warm continuation solves in a row."""
        a, alive = poses.copy(), np.ones(len(poses), dtype=bool)
        count = np.zeros(len(poses))
        for j in range(1, HEADING_STEPS + 1):
            point = start + heading * HEADING_STEP_M * j
            idx = np.nonzero(alive)[0]
            if not len(idx):
                break
            sol = self.arm.kin.solve(np.repeat(point[None], len(idx), 0), a[idx])
            step_ok = sol.success & (joint_seconds(a[idx], np.nan_to_num(sol.actuators), self.cfg).max(-1) < 0.5)
            a[idx[step_ok]] = sol.actuators[step_ok]
            count[idx[step_ok]] += 1
            alive[idx[~step_ok]] = False
        return count

    def move(self, target_base: np.ndarray, heading_base: np.ndarray | None = None) -> bool:
        """Plan a joint-space move to a pose with the tip at ``target_base`` (CRTK move_cp; ``heading_base``: the
        goal orientation's z axis, the way the tip should be able to go on), at the joint speeds and the tip no faster
        than the approach speed; False if no pose reaches it (the arm stays). The move's readings are drawn here, for
        all its poses at once."""
        target = self.base.to_parent(np.asarray(target_base, dtype=np.float64).reshape(1, 3))
        seeds = np.concatenate([self.actuators[None], self.arm.ws.seed_candidates(target, MOVE_SEEDS)[0]])
        goal = self._solve(target_base, seeds, heading_base)
        if goal is None:
            return False
        nodes = self.actuators + np.linspace(0.0, 1.0, MOVE_NODES)[:, None] * (goal - self.actuators)
        tip_path_m = float(np.linalg.norm(np.diff(self.arm.nominal_tip(nodes), axis=0), axis=1).sum())
        seconds = max(float(joint_seconds(self.actuators, goal, self.cfg).max()),
                      tip_path_m / self.cfg.speeds.approach_speed_m_s)
        n = max(int(np.ceil(seconds / self.cfg.control_dt_s)), 1)
        frac = np.linspace(0.0, 1.0, n + 1)[1:]
        path = self.actuators + frac[:, None] * (goal - self.actuators)
        # the tips at every MOVE_FK_STRIDE-th pose, linear in between (the chord of a few tenths of a millimetre
        # of tube arc is off by well under a micrometre); encoder noise through the Jacobian there
        at = np.unique(np.r_[np.arange(0, n, MOVE_FK_STRIDE), n - 1])
        tip, jac = (x.numpy() for x in self.arm.kin.tip_and_jacobian(path[at]))
        true = self.arm.true_tip(path[at])
        lerp = lambda x: np.stack([np.interp(np.arange(n), at, x[:, j]) for j in range(3)], 1)  # noqa: E731
        near = np.searchsorted(at, np.arange(n)).clip(0, len(at) - 1)
        noise = self.arm.read_encoders(np.zeros((n, 4)), self.rng)
        measured = self.base.to_child(lerp(tip) + np.einsum("nij,nj->ni", jac[near], noise))
        distance = self.scene.signed_distance(lerp(true))
        self.path = list(zip(path, measured, distance))[::-1]    # popped from the end, one per tick
        return True

    def servo(self, target_base: np.ndarray) -> bool:
        """Go to a pose with the tip at ``target_base`` now, from the current one (CRTK servo_cp: small steps;
        damped least squares from the current pose); False if it cannot (the arm stays)."""
        self.path = None
        target = np.asarray(target_base, dtype=np.float64).reshape(3)
        if self.overshoot_m > 0:
            step = target - self.measured_tip_m()
            norm = float(np.linalg.norm(step))
            if norm > 0:
                target = target + step / norm * self.overshoot_m
        goal_cam = torch.as_tensor(self.base.to_parent(target[None]))
        kin = self.arm.kin
        a = torch.as_tensor(self.actuators[None], dtype=torch.float64)
        scale = torch.tensor([1.0, self.cfg.ik.length_scale_m] * 2, dtype=torch.float64)
        for _ in range(SERVO_ITERATIONS):
            tip, jac = kin.tip_and_jacobian(a)
            err = goal_cam - tip
            if float(torch.linalg.vector_norm(err)) < SERVO_TOLERANCE_M:
                break
            j = jac * scale
            jjt = j @ j.transpose(1, 2) + SERVO_DAMPING_M ** 2 * torch.eye(3, dtype=torch.float64)
            jt = j.transpose(1, 2)
            dx = (jt @ torch.linalg.solve(jjt, err[:, :, None])).squeeze(2)
            g = kin.limit_gradient(a)[:, :, None]       # self-motion away from the limits, the tip kept
            dx = dx - self.cfg.ik.nullspace_gain * (g - jt @ torch.linalg.solve(jjt, j @ g)).squeeze(2)
            a = torch.clamp(a + dx * scale, kin.lower, kin.upper)
        else:
            if float(torch.linalg.vector_norm(goal_cam - kin.forward(a))) > self.cfg.ik.tolerance_m:
                return False
        self._set(a[0].numpy())
        return True

    def _set(self, actuators: np.ndarray, measured: np.ndarray | None = None, distance: np.ndarray | None = None):
        """Put the arm at ``actuators`` with its reading and signed distance there, where known."""
        self.actuators = np.asarray(actuators, dtype=np.float64)
        key = self.actuators.tobytes()
        self._measured = None if measured is None else (key, np.asarray(measured))
        self._distance = None if distance is None else (key, np.atleast_1d(distance))

    def measured_tip_m(self) -> np.ndarray:
        """The tip (3,) in the base frame by the nominal model of noisy encoder readings (CRTK measured_cp); while
        the arm stands still, the reading of its pose (encoders read the same)."""
        key = self.actuators.tobytes()
        if self._measured is None or self._measured[0] != key:
            measured = self.arm.read_encoders(self.actuators, self.rng)
            self._measured = key, self.base.to_child(self.arm.nominal_tip(measured))[0]
        return self._measured[1].copy()

    def measured_actuators(self) -> np.ndarray:
        """Noisy encoder readings (4,): outer rotation, outer extension, inner rotation, inner extension."""
        return self.arm.read_encoders(self.actuators, self.rng)

    def capacitance_pf(self) -> float:
        """The capacitance sensor's reading now, at the real tip."""
        key = self.actuators.tobytes()
        if self._distance is None or self._distance[0] != key:
            self._distance = key, self.scene.signed_distance(self.arm.true_tip(self.actuators))
        return float(self.sensor.sample(self._distance[1], np.array([self.time_s]))[0])

    def true_tip_m(self) -> np.ndarray:
        """The real tip (3,) in camera_optical (simulation truth, for tests)."""
        return self.arm.true_tip(self.actuators)[0]
