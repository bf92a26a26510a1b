"""The frame tree of a URDF and its transforms for given joint values: what robot_state_publisher computes for
/tf_static (fixed joints) and /tf (movable joints), so bags and the live view can place every link in 3D."""
from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from typing import Mapping

import numpy as np
from scipy.spatial.transform import Rotation

from .errors import ProbeMDEError

MOVABLE = ("revolute", "continuous", "prismatic")


@dataclass(frozen=True)
class FrameTransform:
    """The pose of ``child`` in ``parent``: translation (m) and rotation as a unit quaternion (x, y, z, w)."""

    parent: str
    child: str
    translation_m: tuple[float, float, float]
    rotation_xyzw: tuple[float, float, float, float]


@dataclass(frozen=True)
class _Joint:
    name: str
    kind: str
    parent: str
    child: str
    origin: np.ndarray          # 4x4, parent -> joint frame
    axis: np.ndarray            # unit axis in the joint frame


def _matrix(xyz: np.ndarray, rotation: Rotation) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = rotation.as_matrix()
    m[:3, 3] = xyz
    return m


def _floats(text: str | None, n: int, what: str) -> np.ndarray:
    try:
        values = np.array([float(v) for v in (text or " ".join(["0"] * n)).split()])
    except ValueError:
        raise ProbeMDEError(f"URDF {what} '{text}' is not {n} numbers") from None
    if values.shape != (n,) or not np.isfinite(values).all():
        raise ProbeMDEError(f"URDF {what} '{text}' is not {n} finite numbers")
    return values


class RobotFrames:
    """Joints of a URDF text; ``static()`` and ``moving(positions)`` give parent -> child transforms."""

    def __init__(self, urdf_text: str) -> None:
        try:
            root = ET.fromstring(urdf_text)
        except ET.ParseError as exc:
            raise ProbeMDEError(f"robot description is not valid URDF XML: {exc}") from None
        joints = []
        for j in root.iter("joint"):
            parent, child, origin = j.find("parent"), j.find("child"), j.find("origin")
            name = j.get("name", "")
            if parent is None or child is None:
                raise ProbeMDEError(f"URDF joint '{name}' lacks a parent or child link")
            xyz = _floats(origin.get("xyz") if origin is not None else None, 3, f"joint '{name}' origin xyz")
            rpy = _floats(origin.get("rpy") if origin is not None else None, 3, f"joint '{name}' origin rpy")
            axis_el = j.find("axis")
            axis = _floats(axis_el.get("xyz") if axis_el is not None else "1 0 0", 3, f"joint '{name}' axis")
            norm = np.linalg.norm(axis)
            joints.append(_Joint(name, j.get("type", "fixed"), parent.get("link", ""), child.get("link", ""),
                                 _matrix(xyz, Rotation.from_euler("xyz", rpy)), axis / (norm if norm else 1.0)))
        self.joints = joints
        self.movable = [j.name for j in joints if j.kind in MOVABLE]

    def static(self) -> list[FrameTransform]:
        """Transforms of the fixed joints (/tf_static)."""
        return [_transform(j, j.origin) for j in self.joints if j.kind not in MOVABLE]

    def moving(self, positions: Mapping[str, float]) -> list[FrameTransform]:
        """Transforms of the movable joints named in ``positions`` (rad or m), e.g. one arm's joint state (/tf)."""
        out = []
        for j in self.joints:
            if j.kind not in MOVABLE or j.name not in positions:
                continue
            q = float(positions[j.name])
            if j.kind == "prismatic":
                motion = _matrix(j.axis * q, Rotation.identity())
            else:
                motion = _matrix(np.zeros(3), Rotation.from_rotvec(j.axis * q))
            out.append(_transform(j, j.origin @ motion))
        return out


def _transform(joint: _Joint, m: np.ndarray) -> FrameTransform:
    q = Rotation.from_matrix(m[:3, :3]).as_quat()
    return FrameTransform(joint.parent, joint.child, tuple(float(v) for v in m[:3, 3]), tuple(float(v) for v in q))


def chain_pose(transforms: list[FrameTransform], root: str, link: str) -> np.ndarray:
    """4x4 pose of ``link`` in ``root`` composed from ``transforms`` (a tree: each child once)."""
    by_child = {t.child: t for t in transforms}
    m, frame = np.eye(4), link
    while frame != root:
        t = by_child.get(frame)
        if t is None:
            raise ProbeMDEError(f"no transform chain from '{root}' to '{link}' (stops at '{frame}')")
        m = _matrix(np.array(t.translation_m), Rotation.from_quat(t.rotation_xyzw)) @ m
        frame = t.parent
    return m
