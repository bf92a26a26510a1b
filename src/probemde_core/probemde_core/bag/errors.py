"""Errors and warnings of bag I/O."""
from __future__ import annotations

from ..errors import ProbeMDEError


class BagError(ProbeMDEError):
    """A bag is missing, not an MCAP file, not a ROS 2 bag, lacks a topic, or holds an unknown type."""


class BagTruncatedWarning(UserWarning):
    """A bag was cut short (e.g. by a crash); its complete messages were recovered, the rest lost."""
