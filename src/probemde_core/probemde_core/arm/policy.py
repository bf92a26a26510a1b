"""How the arms probe: every probing option in one frozen record, with one default each. CLI flags, node parameters
and config map onto it here (``from_names``), and every function below the arms' sensor and driver takes its
options from it or as required arguments, so no signature keeps a default of its own."""
from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Any, Mapping

from ..errors import ProbeMDEError
from ..validation import check_float

#: how a batch is visited: in the order that moves each arm least ('travel'), or as the planner sent it ('given')
ORDERS = ("travel", "given")
#: where each probe's slow trace starts: just in front of the predicted surface ('standoff'; a tissue map needed),
#: or the first reachable point of the ray ('ray')
APPROACHES = ("standoff", "ray")
#: how the tubes get from one probe to the next: 'channel' (every probe ends retracted into the channel and the next
#: extends from there) or 'direct' (a probe ends backed off along its own path to a parked pose clear of the tissue,
#: and the next gets to its start by retracting only part of the way, then turning and extending at once, where that
#: keeps clear of the known tissue; else via the channel)
TRANSITS = ("channel", "direct")

__all__ = ["ProbePolicy", "DEFAULT_POLICY", "ORDERS", "APPROACHES", "TRANSITS", "check_order", "check_approach",
           "check_transit"]


def check_order(order: str) -> str:
    """``order`` if it is one of ORDERS, else a ProbeMDEError naming the choices."""
    if order not in ORDERS:
        raise ProbeMDEError(f"probe order must be one of {', '.join(ORDERS)}, got '{order}'")
    return order


def check_approach(approach: str) -> str:
    """``approach`` if it is one of APPROACHES, else a ProbeMDEError naming the choices."""
    if approach not in APPROACHES:
        raise ProbeMDEError(f"approach must be one of {', '.join(APPROACHES)}, got '{approach}'")
    return approach


def check_transit(transit: str) -> str:
    """``transit`` if it is one of TRANSITS, else a ProbeMDEError naming the choices."""
    if transit not in TRANSITS:
        raise ProbeMDEError(f"transit must be one of {', '.join(TRANSITS)}, got '{transit}'")
    return transit


@dataclass(frozen=True)
class ProbePolicy:
    """The arms' probing options. ``transit`` 'direct' and ``order`` 'travel' were chosen on validation scenes
    against 'channel' and 'given' (docs/BENCHMARKS.md, "From probe to probe without the channel" and "The travel
    order from start to start"); ``reach_margin_std`` > 0 keeps the planners to pixels also reached in the depth
    that many predicted stds shallower.
    The loop's re-plans of failed targets are the loop's own (``ProbingLoop(retries=)``)."""

    order: str = "travel"
    approach: str = "standoff"
    transit: str = "direct"
    reach_margin_std: float = 0.0

    def __post_init__(self) -> None:
        check_order(self.order)
        check_approach(self.approach)
        check_transit(self.transit)
        check_float(self.reach_margin_std, "reach_margin_std", 0.0, 100.0, error=ProbeMDEError)

    def replace(self, **changes: Any) -> "ProbePolicy":
        return replace(self, **changes)

    @classmethod
    def from_names(cls, values: Mapping[str, Any], prefix: str = "") -> "ProbePolicy":
        """The policy from a mapping of option names (``order``, ...) each with ``prefix`` (``probe_`` for the arm
        driver's parameters, ``arm_`` for the CLI's flags); options not given keep their defaults."""
        names = {f.name for f in fields(cls)}
        given = {k[len(prefix):]: v for k, v in values.items() if k.startswith(prefix) and k[len(prefix):] in names}
        return cls(**given)


#: every option at its default
DEFAULT_POLICY = ProbePolicy()
