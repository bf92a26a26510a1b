"""What replaying a bag needs besides ROS: the QoS to offer per topic and when each message is due."""
from __future__ import annotations

from collections.abc import Sequence

from .bag_errors import BagError
from .qos import QosProfile

#: depth offered when the recorded history is unknown (rosbag2 records none from DDS discovery)
DEFAULT_DEPTH = 10


def playback_qos(profiles: Sequence[QosProfile]) -> QosProfile:
    """The profile to republish a topic with, from the profiles its publishers offered when recorded.

    Like rosbag2's ``adapt_offer_to_recorded_offers``: if all recorded offers agree on the policies
    that decide compatibility (reliability, durability, deadline, liveliness, lease), offer that
    profile with a keep-last history; otherwise (or with none recorded) the default reliable,
    volatile, keep-last-10 profile. Unknown policies fall back to the system default.
    """
    if not profiles:
        return QosProfile(depth=DEFAULT_DEPTH)
    first = profiles[0]

    def key(p: QosProfile) -> tuple:
        return p.reliability, p.durability, p.deadline_ns, p.liveliness, p.liveliness_lease_duration_ns

    if any(key(p) != key(first) for p in profiles[1:]):
        return QosProfile(depth=DEFAULT_DEPTH)
    depth = first.depth if first.history == "keep_last" and first.depth > 0 else DEFAULT_DEPTH
    known = {f: ("system_default" if getattr(first, f) == "unknown" else getattr(first, f))
             for f in ("reliability", "durability", "liveliness")}
    return first.replace(history="keep_last", depth=depth, **known)


class PlaybackClock:
    """Maps recorded log times to wall-clock times, scaled by ``rate`` (2.0 = twice as fast)."""

    def __init__(self, rate: float, first_log_time_ns: int, start_s: float) -> None:
        if not rate > 0:
            raise BagError(f"playback rate must be positive, got {rate}")
        self.rate = float(rate)
        self.first_log_time_ns = int(first_log_time_ns)
        self.start_s = float(start_s)

    def due_s(self, log_time_ns: int) -> float:
        """Wall-clock time (same clock as ``start_s``) at which a message logged at ``log_time_ns`` is due."""
        return self.start_s + (int(log_time_ns) - self.first_log_time_ns) / 1e9 / self.rate

    def bag_time_ns(self, now_s: float) -> int:
        """The recorded time being played at wall-clock ``now_s`` (what /clock publishes)."""
        return self.first_log_time_ns + int(round((now_s - self.start_s) * self.rate * 1e9))
