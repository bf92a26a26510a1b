"""Errors and warnings of bag I/O."""
from __future__ import annotations

from ...errors import ProbeMDEError


class BagError(ProbeMDEError):
    """A bag is missing, not an MCAP file, not a ROS 2 bag, lacks a topic, or holds an unknown type."""


class BagMetadataError(BagError):
    """A bag directory's metadata.yaml is unreadable or lists missing files (`probemde bag repair` fixes it)."""

    def __init__(self, problem: str, hint: str = "") -> None:
        super().__init__(f"{problem}; {hint}" if hint else problem)
        self.problem = problem          # what is wrong, without the hint (for a note that the repair ignored it)


class BagDamagedWarning(UserWarning):
    """Part of a bag could not be read (cut short, a corrupt chunk or summary): the rest is read, the damage skipped."""


class BagTruncatedWarning(BagDamagedWarning):
    """A bag was cut short (e.g. by a crash); its complete messages were recovered, the rest lost."""
