"""QoS profiles in rosbag2's ``offered_qos_profiles`` form (metadata version 9, ROS 2 Jazzy).

rosbag2 stores, per topic, the list of QoS profiles the recorded publishers offered: in the MCAP
channel metadata as a YAML string, in metadata.yaml as a YAML list. Jazzy (version 9) writes
policies by name (``keep_last``, ``reliable``, ``transient_local``, ``automatic``) and durations as
``{sec, nsec}``, with {9223372036, 854775807} for an infinite (unset) duration.
"""
from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import yaml

from .bag_errors import BagError

#: RMW_DURATION_INFINITE as rosbag2 writes it.
INFINITE_SEC, INFINITE_NSEC = 9223372036, 854775807
_INFINITE_NS = INFINITE_SEC * 1_000_000_000 + INFINITE_NSEC

# Policy names by the rmw enum value (rmw/types.h); rosbag2 < version 9 stored these integers.
_HISTORY = ("system_default", "keep_last", "keep_all", "unknown")
_RELIABILITY = ("system_default", "reliable", "best_effort", "unknown", "best_available")
_DURABILITY = ("system_default", "transient_local", "volatile", "unknown", "best_available")
_LIVELINESS = ("system_default", "automatic", "manual_by_node", "manual_by_topic", "unknown", "best_available")


def _policy(value: Any, names: tuple[str, ...], what: str) -> str:
    """A policy given as a name, an rmw integer or an enum (rclpy's IntEnums) -> its rosbag2 name."""
    if isinstance(value, bool):
        raise BagError(f"invalid QoS {what} {value!r}")
    if isinstance(value, int):               # IntEnum members are ints too: use the value
        if 0 <= int(value) < len(names):
            return names[int(value)]
        raise BagError(f"invalid QoS {what} {int(value)}")
    name = str(getattr(value, "name", value)).lower()
    if name not in names:
        raise BagError(f"invalid QoS {what} '{value}' (expected one of {', '.join(names)})")
    return name


def _duration_ns(value: Any) -> int | None:
    """None (infinite), integer nanoseconds, an rclpy Duration or a {sec, nsec} dict -> ns or None."""
    if value is None:
        return None
    if isinstance(value, dict):
        ns = int(value.get("sec", 0)) * 1_000_000_000 + int(value.get("nsec", 0))
    elif hasattr(value, "nanoseconds"):
        ns = int(value.nanoseconds)
    else:
        ns = int(value)
    # 0 is rmw's "default", which every DDS vendor treats as infinite; so is rmw's infinite itself
    return None if ns <= 0 or ns >= _INFINITE_NS else ns


def _duration_dict(ns: int | None) -> dict[str, int]:
    if ns is None:
        return {"sec": INFINITE_SEC, "nsec": INFINITE_NSEC}
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


@dataclass(frozen=True)
class QosProfile:
    """One offered QoS profile; durations in nanoseconds, None meaning infinite (the ROS default)."""

    reliability: str = "reliable"
    durability: str = "volatile"
    history: str = "keep_last"
    depth: int = 10
    deadline_ns: int | None = None
    lifespan_ns: int | None = None
    liveliness: str = "automatic"
    liveliness_lease_duration_ns: int | None = None
    avoid_ros_namespace_conventions: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "reliability", _policy(self.reliability, _RELIABILITY, "reliability"))
        object.__setattr__(self, "durability", _policy(self.durability, _DURABILITY, "durability"))
        object.__setattr__(self, "history", _policy(self.history, _HISTORY, "history"))
        object.__setattr__(self, "liveliness", _policy(self.liveliness, _LIVELINESS, "liveliness"))
        if int(self.depth) < 0:
            raise BagError(f"invalid QoS depth {self.depth}")
        object.__setattr__(self, "depth", int(self.depth))
        for f in ("deadline_ns", "lifespan_ns", "liveliness_lease_duration_ns"):
            object.__setattr__(self, f, _duration_ns(getattr(self, f)))
        object.__setattr__(self, "avoid_ros_namespace_conventions", bool(self.avoid_ros_namespace_conventions))

    @classmethod
    def from_rclpy(cls, profile: Any) -> QosProfile:
        """From an ``rclpy.qos.QoSProfile`` (duck-typed, so this module needs no rclpy).

        A system-default liveliness is recorded as ``automatic``, what the middleware reports for
        it and so what rosbag2 would record for the same publisher.
        """
        liveliness = _policy(profile.liveliness, _LIVELINESS, "liveliness")
        return cls(reliability=profile.reliability, durability=profile.durability, history=profile.history,
                   depth=profile.depth, deadline_ns=profile.deadline, lifespan_ns=profile.lifespan,
                   liveliness="automatic" if liveliness == "system_default" else liveliness,
                   liveliness_lease_duration_ns=profile.liveliness_lease_duration,
                   avoid_ros_namespace_conventions=profile.avoid_ros_namespace_conventions)

    @classmethod
    def from_dict(cls, d: dict) -> QosProfile:
        """From one rosbag2 profile mapping (names as in version 9, or the integers of older versions)."""
        try:
            return cls(reliability=d["reliability"], durability=d["durability"], history=d["history"],
                       depth=d.get("depth", 0), deadline_ns=d.get("deadline"), lifespan_ns=d.get("lifespan"),
                       liveliness=d.get("liveliness", "system_default"),
                       liveliness_lease_duration_ns=d.get("liveliness_lease_duration"),
                       avoid_ros_namespace_conventions=d.get("avoid_ros_namespace_conventions", False))
        except (KeyError, TypeError, ValueError) as exc:
            raise BagError(f"malformed QoS profile {d!r} ({exc})") from None

    def to_dict(self) -> dict[str, Any]:
        """rosbag2's mapping, keys in the order rosbag2 writes them."""
        return {
            "history": self.history,
            "depth": self.depth,
            "reliability": self.reliability,
            "durability": self.durability,
            "deadline": _duration_dict(self.deadline_ns),
            "lifespan": _duration_dict(self.lifespan_ns),
            "liveliness": self.liveliness,
            "liveliness_lease_duration": _duration_dict(self.liveliness_lease_duration_ns),
            "avoid_ros_namespace_conventions": self.avoid_ros_namespace_conventions,
        }

    def replace(self, **changes: Any) -> QosProfile:
        """A copy with some fields changed."""
        return replace(self, **changes)


def as_profiles(qos: Any) -> list[QosProfile]:
    """None, one profile (ours, an rclpy one or a dict) or a sequence of them -> a list of QosProfile."""
    if qos is None:
        return []
    if isinstance(qos, str):
        return qos_from_yaml(qos)
    if isinstance(qos, (list, tuple)):
        return [p for q in qos for p in as_profiles(q)]
    if isinstance(qos, QosProfile):
        return [qos]
    if isinstance(qos, dict):
        return [QosProfile.from_dict(qos)]
    if hasattr(qos, "reliability") and hasattr(qos, "durability"):
        return [QosProfile.from_rclpy(qos)]
    raise BagError(f"cannot use {type(qos).__name__} as a QoS profile")


def qos_to_yaml(profiles: Iterable[QosProfile]) -> str:
    """The ``offered_qos_profiles`` string of an MCAP channel (a block-style YAML list, as yaml-cpp dumps it)."""
    items = [p.to_dict() for p in profiles]
    if not items:
        return ""
    return yaml.safe_dump(items, sort_keys=False, default_flow_style=False).rstrip("\n")


def qos_from_yaml(text: str | Sequence[dict] | None) -> list[QosProfile]:
    """Parse ``offered_qos_profiles`` (a YAML string, or an already parsed list) into profiles."""
    if not text:
        return []
    if isinstance(text, str):
        try:
            items = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise BagError(f"malformed offered_qos_profiles ({exc})") from None
    else:
        items = list(text)
    if not isinstance(items, list) or not all(isinstance(i, dict) for i in items):
        raise BagError("malformed offered_qos_profiles: expected a list of mappings")
    return [QosProfile.from_dict(i) for i in items]
