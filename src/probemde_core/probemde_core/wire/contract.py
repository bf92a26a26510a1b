"""The wire contract of the ProbeMDE graph, in one place (docs/ARCHITECTURE.md): topic names, their ROS
types and QoS kinds, node names, and each node's status on /probemde/status as a typed record.

Pure Python (no rclpy): the nodes, the session monitor, bag tools and tests all read these names, so
what one side publishes is what the other side parses. ``encode_status`` gives exactly the key-value
strings the nodes publish; ``decode_status`` turns received key-values back into a record, or raises
``StatusError`` naming the node, the value and what is wrong with it.
"""
from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

from ..model.map_sanity import MapSanity
from ..validation import INT64_MAX, MAX_IMAGE_SIDE, MAX_SEED, check_float, check_int, shown

# ----------------------------------------------------------------------------- topics

#: the graph's topics by short key
TOPICS: dict[str, str] = {
    "image": "/camera/image_raw", "camera_info": "/camera/camera_info", "ground_truth": "/sim/depth_ground_truth",
    "scene": "/sim/scene_description", "depth": "/probemde/depth", "depth_info": "/probemde/camera_info",
    "variance": "/probemde/variance", "gradient": "/probemde/uncertainty_gradient",
    "targets": "/probemde/probe_targets", "measurements": "/probemde/measurements",
    "joint_states": "/arm/joint_states", "capacitance": "/arm/capacitance", "status": "/probemde/status",
    "markers": "/probemde/markers", "diagnostics": "/diagnostics", "robot_description": "/robot_description",
    "stop": "/probemde/stop", "image_compressed": "/camera/image_raw/compressed",
}

IMAGE_TYPE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE_TYPE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO_TYPE = "sensor_msgs/msg/CameraInfo"
POINT_CLOUD_TYPE = "sensor_msgs/msg/PointCloud2"
JOINT_STATE_TYPE = "sensor_msgs/msg/JointState"
STRING_TYPE = "std_msgs/msg/String"
FLOAT64_TYPE = "std_msgs/msg/Float64"
STATUS_TYPE = "diagnostic_msgs/msg/DiagnosticArray"
MARKERS_TYPE = "visualization_msgs/msg/MarkerArray"

#: topic -> ROS type name of its messages
TOPIC_TYPES: dict[str, str] = {
    TOPICS["image"]: IMAGE_TYPE, TOPICS["camera_info"]: CAMERA_INFO_TYPE, TOPICS["ground_truth"]: IMAGE_TYPE,
    TOPICS["scene"]: STRING_TYPE, TOPICS["depth"]: IMAGE_TYPE, TOPICS["depth_info"]: CAMERA_INFO_TYPE,
    TOPICS["variance"]: IMAGE_TYPE, TOPICS["gradient"]: IMAGE_TYPE, TOPICS["targets"]: POINT_CLOUD_TYPE,
    TOPICS["measurements"]: POINT_CLOUD_TYPE, TOPICS["joint_states"]: JOINT_STATE_TYPE,
    TOPICS["capacitance"]: FLOAT64_TYPE, TOPICS["status"]: STATUS_TYPE, TOPICS["markers"]: MARKERS_TYPE,
    TOPICS["diagnostics"]: STATUS_TYPE, TOPICS["robot_description"]: STRING_TYPE, TOPICS["stop"]: STRING_TYPE,
    TOPICS["image_compressed"]: COMPRESSED_IMAGE_TYPE,
}

#: QoS kinds (probemde_nodes.node_util maps each to its rclpy QoSProfile):
#: stream - camera streams, reliable, small volatile queue; prediction - the MDE server's outputs, as stream but
#: transient-local so late joiners get the last one; latched - last value for late joiners (scene, status);
#: event - every message matters (measurements, arm traces), a few kept transient-local; command - probe
#: targets: reliable but volatile, so an arm driver that (re)starts never acts on a stale batch
QOS_STREAM, QOS_PREDICTION, QOS_LATCHED, QOS_EVENT, QOS_COMMAND = "stream", "prediction", "latched", "event", "command"
QOS_KINDS = (QOS_STREAM, QOS_PREDICTION, QOS_LATCHED, QOS_EVENT, QOS_COMMAND)

#: topic -> the QoS kind its publishers offer (readers subscribe with the same kind)
TOPIC_QOS: dict[str, str] = {
    TOPICS["image"]: QOS_STREAM, TOPICS["camera_info"]: QOS_STREAM, TOPICS["ground_truth"]: QOS_STREAM,
    TOPICS["scene"]: QOS_LATCHED, TOPICS["depth"]: QOS_PREDICTION, TOPICS["depth_info"]: QOS_PREDICTION,
    TOPICS["variance"]: QOS_PREDICTION, TOPICS["gradient"]: QOS_PREDICTION, TOPICS["targets"]: QOS_COMMAND,
    TOPICS["measurements"]: QOS_EVENT, TOPICS["joint_states"]: QOS_EVENT, TOPICS["capacitance"]: QOS_EVENT,
    TOPICS["status"]: QOS_LATCHED, TOPICS["markers"]: QOS_EVENT, TOPICS["diagnostics"]: QOS_STREAM,
    TOPICS["robot_description"]: QOS_LATCHED, TOPICS["stop"]: QOS_COMMAND, TOPICS["image_compressed"]: QOS_STREAM,
}

# ----------------------------------------------------------------------------- nodes


SCENE_PUBLISHER = "scene_publisher"
MDE_SERVER = "mde_server"
PROBE_PLANNER = "probe_planner"
ARM_DRIVER = "arm_driver"
SESSION_RECORDER = "session_recorder"
#: the graph's nodes (each is the module probemde_nodes.nodes.<name>), in the session's start order
NODES = (SESSION_RECORDER, SCENE_PUBLISHER, MDE_SERVER, PROBE_PLANNER, ARM_DRIVER)
#: the live view (`probemde session --foxglove PORT`): started only when asked for
FOXGLOVE_VIEW = "foxglove_view"
#: `probemde session --arm crtk`: the CRTK arm driver in the arm driver's place, and the simulated CRTK device it drives
CRTK_ARM_DRIVER = "crtk_arm_driver"
SIM_CRTK_ARM = "sim_crtk_arm"
OPTIONAL_NODES = (FOXGLOVE_VIEW, CRTK_ARM_DRIVER, SIM_CRTK_ARM)
#: the node `probemde replay` publishes from, and the one a session watches the graph with (no status of their own)
REPLAY = "probemde_replay"
SESSION_MONITOR = "session_monitor"

#: DiagnosticStatus.hardware_id of every ProbeMDE status
HARDWARE_ID = "probemde"


def status_name(node: str) -> str:
    """The DiagnosticStatus name a node publishes its status under: 'probemde/<node>'."""
    return f"probemde/{node}"


# ----------------------------------------------------------------------------- status phases and keys

PHASE_WAITING = "waiting"          # planner, arm: started, nothing to act on yet
PHASE_STREAMING = "streaming"      # scene publisher: a scene is loaded and streamed
PHASE_PREDICTED = "predicted"      # MDE server: outputs for one camera frame published
PHASE_PROBING = "probing"          # planner: targets sent; arm: probing them
PHASE_IDLE = "idle"                # arm: targets answered
PHASE_DONE = "done"                # planner: the session's probing is over (see the reason)

#: why the planner reported done
REASON_BUDGET, REASON_EPSILON, REASON_EXHAUSTIVE = "budget", "epsilon", "exhaustive"

KEY_SEED = "seed"
KEY_VIEW = "view"
KEY_RESOLUTION = "resolution"                  # '<width>x<height>'
KEY_IMAGE_STAMP_NS = "image_stamp_ns"
KEY_MEASUREMENTS = "measurements"
KEY_MEASUREMENTS_STAMP_NS = "measurements_stamp_ns"
KEY_U_TOTAL = "u_total"
KEY_PREDICT_MS = "predict_ms"
KEY_COMPUTED = "computed"
KEY_TOUCH_RESIDUAL_MEDIAN = "touch_residual_median"
KEY_TOUCH_RESIDUAL_MAX = "touch_residual_max"
KEY_U_RATIO = "u_ratio"
KEY_STRATEGY = "strategy"
KEY_ITERATION = "iteration"
KEY_PLANNER_MS_TOTAL = "planner_ms_total"
KEY_BUDGET = "budget"
KEY_PROBES = "probes"
KEY_PREDICTION_STAMP_NS = "prediction_stamp_ns"
KEY_GRID_POINTS = "grid_points"
KEY_REASON = "reason"
KEY_CONTACTS = "contacts"
KEY_SIMULATED_S = "simulated_s"
KEY_COMPUTE_S = "compute_s"
#: the arm's per-outcome probe counts: 'status_<outcome>' (e.g. status_contact)
OUTCOME_PREFIX = "status_"

#: node -> the value keys of its status, in the order they are published (the arm adds status_<outcome> keys)
STATUS_KEYS: dict[str, tuple[str, ...]] = {
    SCENE_PUBLISHER: (KEY_SEED, KEY_VIEW, KEY_RESOLUTION),
    MDE_SERVER: (KEY_IMAGE_STAMP_NS, KEY_MEASUREMENTS, KEY_MEASUREMENTS_STAMP_NS, KEY_U_TOTAL, KEY_PREDICT_MS,
                 KEY_COMPUTED, KEY_TOUCH_RESIDUAL_MEDIAN, KEY_TOUCH_RESIDUAL_MAX, KEY_U_RATIO),
    PROBE_PLANNER: (KEY_STRATEGY, KEY_ITERATION, KEY_PLANNER_MS_TOTAL, KEY_BUDGET, KEY_PROBES, KEY_MEASUREMENTS,
                    KEY_PREDICTION_STAMP_NS, KEY_U_TOTAL, KEY_GRID_POINTS, KEY_REASON),
    ARM_DRIVER: (KEY_PROBES, KEY_CONTACTS, KEY_SIMULATED_S, KEY_COMPUTE_S),
}


class StatusError(ValueError):
    """A status that breaks the contract: unknown node or phase, or a missing, ill-typed or out-of-range value."""


# ----------------------------------------------------------------------------- value codecs

def _int(raw: Any) -> int:
    if isinstance(raw, bool) or not isinstance(raw, (str, int)):
        raise ValueError(raw)
    return int(raw)


def _float(raw: Any) -> float:
    if isinstance(raw, bool) or not isinstance(raw, (str, int, float)):
        raise ValueError(raw)
    return float(raw)


_BOOLS = {"true": True, "false": False, "1": True, "0": False}


def _bool(raw: Any) -> bool:
    if isinstance(raw, bool):
        return raw
    if not isinstance(raw, str) or raw.strip().lower() not in _BOOLS:
        raise ValueError(raw)
    return _BOOLS[raw.strip().lower()]


def _str(raw: Any) -> str:
    if not isinstance(raw, str):
        raise ValueError(raw)
    return raw


def _resolution(raw: Any) -> tuple[int, int]:
    w, h = _str(raw).split("x")
    return _int(w), _int(h)


_WHAT = {_int: "an integer", _float: "a number", _bool: "a boolean (True/False)", _str: "a string",
         _resolution: "a resolution '<width>x<height>'"}


class _Reader:
    """Reads one status's values, raising StatusError that names the node and the value."""

    def __init__(self, node: str, values: Mapping[str, Any]) -> None:
        self.node, self.values = node, values

    def error(self, key: str, problem: str) -> StatusError:
        return StatusError(f"status {status_name(self.node)}: value '{key}' {problem}")

    def get(self, key: str, parse: Callable[[Any], Any], required: bool = True) -> Any:
        if key not in self.values:
            if required:
                raise self.error(key, "is missing")
            return None
        raw = self.values[key]
        try:
            return parse(raw)
        except (TypeError, ValueError):
            raise self.error(key, f"= {shown(raw)} is not {_WHAT[parse]}") from None


# ----------------------------------------------------------------------------- value ranges

#: integer ranges: a count (probes, iterations, points), a stamp (any int64, as a ROS Time may be negative),
#: a seed or view index, an image side in pixels
COUNT = (0, INT64_MAX)
STAMP_NS = (-INT64_MAX - 1, INT64_MAX)
SEED = (0, MAX_SEED)
IMAGE_SIDE = (1, MAX_IMAGE_SIDE)
#: amounts (finite, non-negative) with their unit and largest plausible value: a session's times (a billion
#: seconds is three decades) and U_total (a sum of pixel variances: at most 16384^2 pixels of 10 m depth, below 1e11)
SECONDS = ("s", 1e9)
MILLISECONDS = ("ms", 1e12)
U_TOTAL = ("m^2", 1e12)
#: the map-sanity figures (probemde_core.model.map_sanity): a touch residual |ln predicted - ln touched depth| (unitless;
#: reported up to 1e3) and a ratio of U_totals (unitless; reported up to 1e12)
TOUCH_RESIDUAL = ("", 1e3)
U_RATIO = ("", 1e12)

# ----------------------------------------------------------------------------- status records

@dataclass(frozen=True, kw_only=True)
class StatusRecord:
    """One node's status: the phase (DiagnosticStatus.message) and its typed values, each checked against its
    range (``ints``: field -> (lo, hi); ``amounts``: field -> (unit, largest) of a finite, non-negative number)."""

    node: ClassVar[str]
    phases: ClassVar[tuple[str, ...]]
    ints: ClassVar[dict[str, tuple[int, int]]] = {}
    amounts: ClassVar[dict[str, tuple[str, float]]] = {}
    phase: str

    def __post_init__(self) -> None:
        if self.phase not in self.phases:
            raise StatusError(f"status {status_name(self.node)}: phase '{self.phase}' is not one of "
                              f"{', '.join(self.phases)}")
        for key, (lo, hi) in self.ints.items():
            if getattr(self, key) is not None:
                check_int(getattr(self, key), self._field(key), lo, hi, error=StatusError)
        for key, (unit, hi) in self.amounts.items():
            if getattr(self, key) is not None:
                check_float(getattr(self, key), self._field(key), 0.0, hi, unit=unit, error=StatusError)

    def _field(self, key: str) -> str:
        return f"status {status_name(self.node)}: value '{key}'"

    def values(self) -> dict[str, str]:
        """The key-value strings published for this status."""
        raise NotImplementedError

    @classmethod
    def from_values(cls, phase: str, values: Mapping[str, Any]) -> StatusRecord:
        """The record of received values; StatusError if one is missing or ill-typed (extra keys are ignored)."""
        raise NotImplementedError


@dataclass(frozen=True, kw_only=True)
class ScenePublisherStatus(StatusRecord):
    """The simulated camera's scene: published once per loaded scene."""

    node: ClassVar[str] = SCENE_PUBLISHER
    phases: ClassVar[tuple[str, ...]] = (PHASE_STREAMING,)
    ints: ClassVar[dict[str, tuple[int, int]]] = {"seed": SEED, "view": SEED, "width": IMAGE_SIDE,
                                                  "height": IMAGE_SIDE}
    phase: str = PHASE_STREAMING
    seed: int
    view: int
    width: int
    height: int

    def values(self) -> dict[str, str]:
        return {KEY_SEED: str(self.seed), KEY_VIEW: str(self.view), KEY_RESOLUTION: f"{self.width}x{self.height}"}

    @classmethod
    def from_values(cls, phase: str, values: Mapping[str, Any]) -> ScenePublisherStatus:
        r = _Reader(cls.node, values)
        width, height = r.get(KEY_RESOLUTION, _resolution)
        return cls(phase=phase, seed=r.get(KEY_SEED, _int), view=r.get(KEY_VIEW, _int), width=width, height=height)


@dataclass(frozen=True, kw_only=True)
class ServerStatus(StatusRecord):
    """The MDE server's outputs for one camera frame: which image and measurements they were computed from, and the
    prediction's map-sanity figure (probemde_core.model.map_sanity; None in a status from before it was published)."""

    node: ClassVar[str] = MDE_SERVER
    phases: ClassVar[tuple[str, ...]] = (PHASE_PREDICTED,)
    ints: ClassVar[dict[str, tuple[int, int]]] = {KEY_IMAGE_STAMP_NS: STAMP_NS, KEY_MEASUREMENTS: COUNT,
                                                  KEY_MEASUREMENTS_STAMP_NS: STAMP_NS}
    amounts: ClassVar[dict[str, tuple[str, float]]] = {
        KEY_U_TOTAL: U_TOTAL, KEY_PREDICT_MS: MILLISECONDS, KEY_TOUCH_RESIDUAL_MEDIAN: TOUCH_RESIDUAL,
        KEY_TOUCH_RESIDUAL_MAX: TOUCH_RESIDUAL, KEY_U_RATIO: U_RATIO}
    phase: str = PHASE_PREDICTED
    image_stamp_ns: int                # stamp of the camera image (and of the outputs)
    measurements: int                  # sparse points the prediction used
    measurements_stamp_ns: int         # stamp of the measurements cloud it used (0: none yet)
    u_total: float                     # the prediction's U_total [m^2]; published as %.6e
    predict_ms: float                  # ensemble time, 0 when the cached prediction was reused; published as %.1f
    computed: bool                     # False: the cached prediction of the same image and measurements
    touch_residual_median: float | None = None  # median |ln pred - ln touched depth| at touched pixels; as %.4f
    touch_residual_max: float | None = None     # the largest of them; published as %.4f
    u_ratio: float | None = None       # U_total over that of the image without touches; published as %.4f

    @property
    def sanity(self) -> MapSanity | None:
        """The prediction's map-sanity figure, or None when the status does not carry it."""
        figures = (self.touch_residual_median, self.touch_residual_max, self.u_ratio)
        if any(f is None for f in figures):
            return None
        return MapSanity(*figures)

    def values(self) -> dict[str, str]:
        out = {KEY_IMAGE_STAMP_NS: str(self.image_stamp_ns), KEY_MEASUREMENTS: str(self.measurements),
               KEY_MEASUREMENTS_STAMP_NS: str(self.measurements_stamp_ns), KEY_U_TOTAL: f"{self.u_total:.6e}",
               KEY_PREDICT_MS: f"{self.predict_ms:.1f}", KEY_COMPUTED: str(bool(self.computed))}
        for key in (KEY_TOUCH_RESIDUAL_MEDIAN, KEY_TOUCH_RESIDUAL_MAX, KEY_U_RATIO):
            if getattr(self, key) is not None:
                out[key] = f"{getattr(self, key):.4f}"
        return out

    @classmethod
    def from_values(cls, phase: str, values: Mapping[str, Any]) -> ServerStatus:
        r = _Reader(cls.node, values)
        return cls(phase=phase, image_stamp_ns=r.get(KEY_IMAGE_STAMP_NS, _int),
                   measurements=r.get(KEY_MEASUREMENTS, _int),
                   measurements_stamp_ns=r.get(KEY_MEASUREMENTS_STAMP_NS, _int), u_total=r.get(KEY_U_TOTAL, _float),
                   predict_ms=r.get(KEY_PREDICT_MS, _float), computed=r.get(KEY_COMPUTED, _bool),
                   touch_residual_median=r.get(KEY_TOUCH_RESIDUAL_MEDIAN, _float, False),
                   touch_residual_max=r.get(KEY_TOUCH_RESIDUAL_MAX, _float, False),
                   u_ratio=r.get(KEY_U_RATIO, _float, False))


#: planner phases whose status names the prediction it acted on
_PREDICTION_PHASES = (PHASE_PROBING, PHASE_DONE)


@dataclass(frozen=True, kw_only=True)
class PlannerStatus(StatusRecord):
    """The probe planner's progress. In 'probing' and 'done' it names the prediction it acted on
    (probes, measurements, prediction_stamp_ns, u_total); 'done' also says why (reason)."""

    node: ClassVar[str] = PROBE_PLANNER
    phases: ClassVar[tuple[str, ...]] = (PHASE_WAITING, PHASE_PROBING, PHASE_DONE)
    ints: ClassVar[dict[str, tuple[int, int]]] = {
        KEY_ITERATION: COUNT, KEY_BUDGET: COUNT, KEY_PROBES: COUNT, KEY_MEASUREMENTS: COUNT,
        KEY_PREDICTION_STAMP_NS: STAMP_NS, KEY_GRID_POINTS: COUNT}
    amounts: ClassVar[dict[str, tuple[str, float]]] = {KEY_PLANNER_MS_TOTAL: MILLISECONDS, KEY_U_TOTAL: U_TOTAL}
    strategy: str
    iteration: int
    planner_ms_total: float            # published as %.2f
    budget: int                        # probes allowed (exhaustive mode: the grid points)
    probes: int | None = None          # probes sent before this prediction
    measurements: int | None = None    # sparse points in the prediction
    prediction_stamp_ns: int | None = None
    u_total: float | None = None       # published as %.6e
    grid_points: int | None = None     # exhaustive mode only
    reason: str | None = None          # 'done' only: budget | epsilon | exhaustive

    def __post_init__(self) -> None:
        super().__post_init__()
        need = [KEY_PROBES, KEY_MEASUREMENTS, KEY_PREDICTION_STAMP_NS, KEY_U_TOTAL] \
            if self.phase in _PREDICTION_PHASES else []
        need += [KEY_REASON] if self.phase == PHASE_DONE else []
        missing = [k for k in need if getattr(self, k) is None]
        if missing:
            raise StatusError(f"status {status_name(self.node)}: value '{missing[0]}' is missing "
                              f"(required in phase '{self.phase}')")

    def values(self) -> dict[str, str]:
        out = {KEY_STRATEGY: self.strategy, KEY_ITERATION: str(self.iteration),
               KEY_PLANNER_MS_TOTAL: f"{self.planner_ms_total:.2f}", KEY_BUDGET: str(self.budget)}
        for key in (KEY_PROBES, KEY_MEASUREMENTS, KEY_PREDICTION_STAMP_NS):
            if getattr(self, key) is not None:
                out[key] = str(getattr(self, key))
        if self.u_total is not None:
            out[KEY_U_TOTAL] = f"{self.u_total:.6e}"
        if self.grid_points is not None:
            out[KEY_GRID_POINTS] = str(self.grid_points)
        if self.reason is not None:
            out[KEY_REASON] = self.reason
        return out

    @classmethod
    def from_values(cls, phase: str, values: Mapping[str, Any]) -> PlannerStatus:
        r = _Reader(cls.node, values)
        named = phase in _PREDICTION_PHASES
        return cls(phase=phase, strategy=r.get(KEY_STRATEGY, _str), iteration=r.get(KEY_ITERATION, _int),
                   planner_ms_total=r.get(KEY_PLANNER_MS_TOTAL, _float), budget=r.get(KEY_BUDGET, _int),
                   probes=r.get(KEY_PROBES, _int, named), measurements=r.get(KEY_MEASUREMENTS, _int, named),
                   prediction_stamp_ns=r.get(KEY_PREDICTION_STAMP_NS, _int, named),
                   u_total=r.get(KEY_U_TOTAL, _float, named), grid_points=r.get(KEY_GRID_POINTS, _int, False),
                   reason=r.get(KEY_REASON, _str, phase == PHASE_DONE))


@dataclass(frozen=True, kw_only=True)
class ArmStatus(StatusRecord):
    """The arm driver's totals: probes, contacts, times, and probes per outcome (published as
    status_<outcome>, in first-seen order). ``outcomes`` also accepts a mapping."""

    node: ClassVar[str] = ARM_DRIVER
    phases: ClassVar[tuple[str, ...]] = (PHASE_WAITING, PHASE_PROBING, PHASE_IDLE)
    ints: ClassVar[dict[str, tuple[int, int]]] = {KEY_PROBES: COUNT, KEY_CONTACTS: COUNT}
    amounts: ClassVar[dict[str, tuple[str, float]]] = {KEY_SIMULATED_S: SECONDS, KEY_COMPUTE_S: SECONDS}
    probes: int
    contacts: int
    simulated_s: float                 # simulated probing time [s]; published as %.2f
    compute_s: float                   # compute time of the simulation [s]; published as %.3f
    outcomes: tuple[tuple[str, int], ...] = ()

    def __post_init__(self) -> None:
        super().__post_init__()
        if isinstance(self.outcomes, Mapping):
            object.__setattr__(self, "outcomes", tuple(self.outcomes.items()))
        else:
            object.__setattr__(self, "outcomes", tuple((str(k), v) for k, v in self.outcomes))
        for k, v in self.outcomes:
            check_int(v, self._field(f"{OUTCOME_PREFIX}{k}"), *COUNT, error=StatusError)

    @property
    def outcome_counts(self) -> dict[str, int]:
        """Probes per outcome, e.g. {'contact': 4, 'miss': 1}."""
        return dict(self.outcomes)

    def values(self) -> dict[str, str]:
        return {KEY_PROBES: str(self.probes), KEY_CONTACTS: str(self.contacts),
                KEY_SIMULATED_S: f"{self.simulated_s:.2f}", KEY_COMPUTE_S: f"{self.compute_s:.3f}",
                **{f"{OUTCOME_PREFIX}{k}": str(v) for k, v in self.outcomes}}

    @classmethod
    def from_values(cls, phase: str, values: Mapping[str, Any]) -> ArmStatus:
        r = _Reader(cls.node, values)
        outcomes = tuple((k[len(OUTCOME_PREFIX):], r.get(k, _int)) for k in values
                         if k.startswith(OUTCOME_PREFIX) and len(k) > len(OUTCOME_PREFIX))
        return cls(phase=phase, probes=r.get(KEY_PROBES, _int), contacts=r.get(KEY_CONTACTS, _int),
                   simulated_s=r.get(KEY_SIMULATED_S, _float), compute_s=r.get(KEY_COMPUTE_S, _float),
                   outcomes=outcomes)


#: status name -> its record class
STATUS_RECORDS: dict[str, type[StatusRecord]] = {
    status_name(cls.node): cls for cls in (ScenePublisherStatus, ServerStatus, PlannerStatus, ArmStatus)}


def encode_status(record: StatusRecord) -> tuple[str, str, dict[str, str]]:
    """(name, phase, values) exactly as the node publishes them in its DiagnosticStatus."""
    return status_name(record.node), record.phase, record.values()


def decode_status(name: str, phase: str, values: Mapping[str, Any]) -> StatusRecord:
    """The record of a received status; StatusError on an unknown name or phase, or a missing or
    ill-typed value. Keys the contract does not name are ignored."""
    cls = STATUS_RECORDS.get(name)
    if cls is None:
        raise StatusError(f"status '{name}' is no ProbeMDE node's (expected one of {', '.join(STATUS_RECORDS)})")
    if phase not in cls.phases:
        raise StatusError(f"status {name}: phase '{phase}' is not one of {', '.join(cls.phases)}")
    return cls.from_values(phase, values)

