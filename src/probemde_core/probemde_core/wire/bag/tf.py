"""/tf_static and /tf as tf2_msgs/msg/TFMessage in CDR, from the robot description and joint states (what
robot_state_publisher would publish): tf2_msgs has no Python wheel, so the bag and the live view get them from
here (rosbags' serializer) instead of over DDS."""
from __future__ import annotations

import math
from typing import Sequence

from ...frames import FrameTransform, RobotFrames
from .typestore import jazzy_typestore

TF_TYPE = "tf2_msgs/msg/TFMessage"
TF_TOPIC, TF_STATIC_TOPIC = "/tf", "/tf_static"


def tf_message_cdr(transforms: Sequence[FrameTransform], stamp_ns: int) -> bytes:
    """One TFMessage holding ``transforms`` stamped ``stamp_ns``, CDR-serialized."""
    store = jazzy_typestore()
    t = store.types
    stamp = t["builtin_interfaces/msg/Time"](sec=int(stamp_ns // 1_000_000_000), nanosec=int(stamp_ns % 1_000_000_000))
    msgs = [t["geometry_msgs/msg/TransformStamped"](
        header=t["std_msgs/msg/Header"](stamp=stamp, frame_id=f.parent), child_frame_id=f.child,
        transform=t["geometry_msgs/msg/Transform"](translation=t["geometry_msgs/msg/Vector3"](*f.translation_m),
                                                   rotation=t["geometry_msgs/msg/Quaternion"](*f.rotation_xyzw)))
        for f in transforms]
    return bytes(store.serialize_cdr(t[TF_TYPE](transforms=msgs), TF_TYPE))


class TransformStream:
    """Feed it the robot description and joint states; it answers with the (topic, CDR bytes) to publish."""

    def __init__(self) -> None:
        self.frames: RobotFrames | None = None
        self.latest: dict[str, FrameTransform] = {}     # child frame -> its latest moving transform

    def description(self, urdf_text: str, stamp_ns: int) -> list[tuple[str, bytes]]:
        """A new robot description: its fixed joints on /tf_static, its movable ones at zero on /tf."""
        self.frames = RobotFrames(urdf_text)
        home = self.frames.moving({name: 0.0 for name in self.frames.movable})
        self.latest = {f.child: f for f in home}
        return [(TF_STATIC_TOPIC, tf_message_cdr(self.frames.static(), stamp_ns)),
                (TF_TOPIC, tf_message_cdr(home, stamp_ns))]

    def current(self, stamp_ns: int) -> bytes | None:
        """One /tf message with the latest transform of every moving frame, stamped ``stamp_ns``: what a late
        joiner needs to place all links (None before a description)."""
        return tf_message_cdr(list(self.latest.values()), stamp_ns) if self.latest else None

    def joint_state(self, names: Sequence[str], positions: Sequence[float], stamp_ns: int) -> list[tuple[str, bytes]]:
        """The named joints' transforms on /tf (nothing before a description, for unknown joints or non-finite
        values)."""
        if self.frames is None or len(names) != len(positions):
            return []
        moving = self.frames.moving({n: q for n, q in zip(names, positions) if math.isfinite(q)})
        self.latest.update((f.child, f) for f in moving)
        return [(TF_TOPIC, tf_message_cdr(moving, stamp_ns))] if moving else []
