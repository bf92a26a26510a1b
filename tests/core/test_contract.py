"""The wire contract: topic tables, and status records that encode to exactly the strings the nodes published
before the contract existed, decode back, and reject missing or ill-typed values. Pure: no rclpy."""
import dataclasses
import math
import re
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from probemde_core.wire import contract as c
from probemde_core.camera import PinholeCamera
from probemde_core.model.map_sanity import MapSanity, MapSanityLimits
from probemde_core.wire.messages import camera_from_info, status_records

# ----------------------------------------------------------------------------- topics and names

#: the topic names as the nodes spelled them before the contract (node_util.TOPICS)
WIRE_TOPICS = {
    "image": "/camera/image_raw", "camera_info": "/camera/camera_info", "ground_truth": "/sim/depth_ground_truth",
    "scene": "/sim/scene_description", "depth": "/probemde/depth", "depth_info": "/probemde/camera_info",
    "variance": "/probemde/variance", "gradient": "/probemde/uncertainty_gradient",
    "targets": "/probemde/probe_targets", "measurements": "/probemde/measurements",
    "joint_states": "/arm/joint_states", "capacitance": "/arm/capacitance", "status": "/probemde/status",
    "markers": "/probemde/markers", "diagnostics": "/diagnostics", "robot_description": "/robot_description",
    "stop": "/probemde/stop", "image_compressed": "/camera/image_raw/compressed",
}


def test_contract_and_messages_import_no_rclpy():
    code = ("import sys, probemde_core.wire.contract, probemde_core.wire.messages; "
            "sys.exit(any(m == 'rclpy' or m.startswith('rclpy.') for m in sys.modules))")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_topic_tables_cover_every_topic_with_a_type_and_a_qos_kind():
    assert c.TOPICS == WIRE_TOPICS
    assert set(c.TOPIC_TYPES) == set(c.TOPICS.values()) == set(c.TOPIC_QOS)
    assert set(c.TOPIC_QOS.values()) <= set(c.QOS_KINDS)
    for type_name in c.TOPIC_TYPES.values():
        pkg, ns, name = type_name.split("/")
        assert ns == "msg" and pkg and name[0].isupper()
    assert c.TOPIC_TYPES[c.TOPICS["status"]] == "diagnostic_msgs/msg/DiagnosticArray"
    assert c.TOPIC_QOS[c.TOPICS["status"]] == c.QOS_LATCHED
    assert {c.TOPIC_QOS[c.TOPICS[k]] for k in ("depth", "depth_info", "variance", "gradient")} == {c.QOS_PREDICTION}
    assert c.TOPIC_QOS[c.TOPICS["targets"]] == c.QOS_COMMAND          # volatile: no stale batch for a new arm
    assert c.TOPIC_QOS[c.TOPICS["robot_description"]] == c.QOS_LATCHED


def test_node_and_status_names():
    assert c.NODES == ("session_recorder", "scene_publisher", "mde_server", "probe_planner", "arm_driver")
    assert c.status_name(c.MDE_SERVER) == "probemde/mde_server"
    assert set(c.STATUS_RECORDS) == {"probemde/scene_publisher", "probemde/mde_server", "probemde/probe_planner",
                                     "probemde/arm_driver"}
    for name, cls in c.STATUS_RECORDS.items():
        assert c.status_name(cls.node) == name and cls.node in c.NODES
        assert set(c.STATUS_KEYS[cls.node]) <= {f.name for f in dataclasses.fields(cls)} | {c.KEY_RESOLUTION}


# ----------------------------------------------------------------------------- strategies
# Each draws a record and the values the node published for it before the contract, built as the node built
# them (its dict, then str() of every value, as conversions.status_array does).

stamps = st.integers(0, 2**63 - 1)
counts = st.integers(0, 10**6)
floats = st.floats(0.0, 1e6, allow_nan=False)     # U_total: a sum of variances
small = st.floats(0.0, 1e7, allow_nan=False)


def legacy(values: dict) -> list[tuple[str, str]]:
    return [(str(k), str(v)) for k, v in values.items()]


@st.composite
def scene_status(draw):
    seed, view, w, h = draw(st.integers(0, 2**31 - 1)), draw(counts), draw(st.integers(8, 4096)), draw(
        st.integers(8, 4096))
    old = {"seed": seed, "view": view, "resolution": f"{w}x{h}"}
    return c.ScenePublisherStatus(seed=seed, view=view, width=w, height=h), "streaming", legacy(old)


@st.composite
def server_status(draw):
    stamp, n, mstamp, u, ms, computed = (draw(stamps), draw(counts), draw(stamps), draw(floats), draw(small),
                                         draw(st.booleans()))
    old = {"image_stamp_ns": stamp, "measurements": n, "measurements_stamp_ns": mstamp, "u_total": f"{u:.6e}",
           "predict_ms": f"{ms if computed else 0.0:.1f}", "computed": computed}
    sanity = {}
    if draw(st.booleans()):                # a status from before the map-sanity figure was published has none
        residual = st.floats(0.0, 1e3, allow_nan=False)
        sanity = {"touch_residual_median": draw(residual), "touch_residual_max": draw(residual),
                  "u_ratio": draw(st.floats(0.0, 1e12, allow_nan=False))}
        old.update({k: f"{v:.4f}" for k, v in sanity.items()})
    rec = c.ServerStatus(image_stamp_ns=stamp, measurements=n, measurements_stamp_ns=mstamp, u_total=u,
                         predict_ms=ms if computed else 0.0, computed=computed, **sanity)
    return rec, "predicted", legacy(old)


@st.composite
def planner_status(draw):
    phase = draw(st.sampled_from(["waiting", "probing", "done"]))
    exhaustive = draw(st.booleans())
    strategy, iteration, planner_ms, budget = draw(st.text()), draw(counts), draw(small), draw(counts)
    old = {"strategy": strategy, "iteration": iteration, "planner_ms_total": f"{planner_ms:.2f}", "budget": budget}
    kw = {}
    if phase != "waiting":
        probes, stamp, u = draw(counts), draw(stamps), draw(floats)
        server_measurements, server_u = str(draw(counts)), f"{u:.6e}"    # passed through from the server's status
        values = {"probes": probes, "measurements": server_measurements, "prediction_stamp_ns": stamp,
                  "u_total": server_u}
        kw = dict(probes=probes, measurements=int(server_measurements), prediction_stamp_ns=stamp,
                  u_total=float(server_u))
        if exhaustive:
            grid = draw(counts)
            values.update(budget=grid, grid_points=grid)
            kw.update(grid_points=grid)
            budget = grid
        if phase == "done":
            reason = "exhaustive" if exhaustive else draw(st.sampled_from(["budget", "epsilon"]))
            values = {**values, "reason": reason}
            kw.update(reason=reason)
        old = {**old, **values}
    rec = c.PlannerStatus(phase=phase, strategy=strategy, iteration=iteration, planner_ms_total=planner_ms,
                          budget=budget, **kw)
    return rec, phase, legacy(old)


@st.composite
def arm_status(draw):
    phase = draw(st.sampled_from(["waiting", "probing", "idle"]))
    outcomes = draw(st.dictionaries(st.text(min_size=1), st.integers(1, 1000), max_size=4))
    contacts, sim_s, comp_s = draw(counts), draw(small), draw(small)
    old = {"probes": sum(outcomes.values()), "contacts": contacts, "simulated_s": f"{sim_s:.2f}",
           "compute_s": f"{comp_s:.3f}", **{f"status_{k}": v for k, v in outcomes.items()}}
    rec = c.ArmStatus(phase=phase, probes=sum(outcomes.values()), contacts=contacts, simulated_s=sim_s,
                      compute_s=comp_s, outcomes=outcomes)
    return rec, phase, legacy(old)


any_status = st.one_of(scene_status(), server_status(), planner_status(), arm_status())

#: float fields and the format they are published in
FLOAT_FORMATS = {"u_total": ".6e", "predict_ms": ".1f", "planner_ms_total": ".2f", "simulated_s": ".2f",
                 "compute_s": ".3f", "touch_residual_median": ".4f", "touch_residual_max": ".4f", "u_ratio": ".4f"}


def as_published(rec: c.StatusRecord) -> c.StatusRecord:
    """The record with its floats rounded as the wire carries them."""
    rounded = {k: float(format(getattr(rec, k), f)) for k, f in FLOAT_FORMATS.items()
               if hasattr(rec, k) and getattr(rec, k) is not None}
    return dataclasses.replace(rec, **rounded)


# ----------------------------------------------------------------------------- round trips

@settings(max_examples=300, deadline=None)
@given(any_status)
def test_encode_gives_exactly_the_strings_published_before(case):
    rec, phase, old = case
    name, got_phase, values = c.encode_status(rec)
    assert name == c.status_name(rec.node) and got_phase == phase
    assert list(values.items()) == old                     # same keys, same order, same strings


@settings(max_examples=300, deadline=None)
@given(any_status)
def test_decode_inverts_encode(case):
    rec = case[0]
    wire = c.encode_status(rec)
    back = c.decode_status(*wire)
    assert type(back) is type(rec) and back == as_published(rec)
    assert c.encode_status(back) == wire


@settings(max_examples=100, deadline=None)
@given(any_status, st.dictionaries(st.text().map(lambda s: "x_" + s), st.text(), max_size=3))
def test_unknown_keys_are_ignored(case, extra):
    name, phase, values = c.encode_status(case[0])
    assert c.decode_status(name, phase, {**extra, **values}) == c.decode_status(name, phase, values)


#: the MDE server's map-sanity keys: optional, as a status from before them has none
SANITY_KEYS = (c.KEY_TOUCH_RESIDUAL_MEDIAN, c.KEY_TOUCH_RESIDUAL_MAX, c.KEY_U_RATIO)


def test_a_server_status_carries_its_map_sanity_figure_and_one_from_before_it_still_parses():
    old = {"image_stamp_ns": "5", "measurements": "3", "measurements_stamp_ns": "4", "u_total": "1.000000e-06",
           "predict_ms": "12.0", "computed": "True"}
    before = c.decode_status("probemde/mde_server", "predicted", old)
    assert before.sanity is None and before.u_ratio is None and list(before.values()) == list(old)
    now = c.decode_status("probemde/mde_server", "predicted", {**old, "touch_residual_median": "0.0312",
                                                                "touch_residual_max": "0.2000", "u_ratio": "2.5000"})
    assert now.sanity == MapSanity(0.0312, 0.2, 2.5)
    assert list(now.values())[-3:] == list(SANITY_KEYS) and now.values()["u_ratio"] == "2.5000"
    assert "max_u_ratio 1.5" in now.sanity.problem(MapSanityLimits())
    assert c.STATUS_KEYS[c.MDE_SERVER][-3:] == SANITY_KEYS
    with pytest.raises(c.StatusError, match="'u_ratio' = 'high' is not a number"):
        c.decode_status("probemde/mde_server", "predicted", {**old, "u_ratio": "high"})


def test_outcome_counts_keep_the_arm_order():
    rec = c.ArmStatus(phase="idle", probes=3, contacts=2, simulated_s=1.0, compute_s=0.1,
                      outcomes={"miss": 1, "contact": 2})
    assert rec.outcomes == (("miss", 1), ("contact", 2)) and rec.outcome_counts == {"miss": 1, "contact": 2}
    assert list(c.encode_status(rec)[2])[-2:] == ["status_miss", "status_contact"]


# ----------------------------------------------------------------------------- rejection

#: value keys whose every string is well-typed
FREE_TEXT = {"strategy", "reason"}


def required_keys(rec: c.StatusRecord) -> list[str]:
    name, phase, values = c.encode_status(rec)
    optional = {"grid_points", *SANITY_KEYS} | {k for k in values if k.startswith(c.OUTCOME_PREFIX)}
    return [k for k in values if k not in optional]


@settings(max_examples=200, deadline=None)
@given(any_status, st.data())
def test_decode_rejects_a_missing_value_naming_node_and_key(case, data):
    rec = case[0]
    name, phase, values = c.encode_status(rec)
    key = data.draw(st.sampled_from(required_keys(rec)))
    del values[key]
    with pytest.raises(c.StatusError, match=re.escape(f"{name}: value '{key}' is missing")):
        c.decode_status(name, phase, values)


@settings(max_examples=200, deadline=None)
@given(any_status, st.data(), st.sampled_from(["", "abc", "1.5.2", "12x", "None", "[1]"]))
def test_decode_rejects_an_ill_typed_value_naming_node_and_key(case, data, bad):
    rec = case[0]
    name, phase, values = c.encode_status(rec)
    typed = [k for k in values if k not in FREE_TEXT]
    if not typed:
        return
    key = data.draw(st.sampled_from(typed))
    values[key] = bad
    with pytest.raises(c.StatusError, match=re.escape(f"{name}: value '{key}' = {bad!r} is not")):
        c.decode_status(name, phase, values)


@pytest.mark.parametrize("name, phase, values, match", [
    ("probemde/session", "done", {}, "no ProbeMDE node's"),
    ("probemde/mde_server", "probing", {}, "phase 'probing' is not one of predicted"),
    ("probemde/probe_planner", "done", {"strategy": "random", "iteration": "1", "planner_ms_total": "0.50",
                                        "budget": "5", "probes": "5", "measurements": "5",
                                        "prediction_stamp_ns": "7", "u_total": "1e-6"}, "'reason' is missing"),
    ("probemde/mde_server", "predicted", {"image_stamp_ns": "1", "measurements": "0", "measurements_stamp_ns": "0",
                                          "u_total": "1e-6", "predict_ms": "1.0", "computed": "maybe"},
     "'computed' = 'maybe' is not a boolean"),
    ("probemde/scene_publisher", "streaming", {"seed": "1", "view": "0", "resolution": "64"}, "resolution"),
    ("probemde/arm_driver", "idle", {"probes": "1", "contacts": "1", "simulated_s": "0.10", "compute_s": "0.010",
                                     "status_contact": "one"}, "'status_contact' = 'one' is not an integer"),
])
def test_decode_rejects_contract_breaks(name, phase, values, match):
    with pytest.raises(c.StatusError, match=match) as info:
        c.decode_status(name, phase, values)
    assert isinstance(info.value, ValueError)


#: wire strings no numeric status value may take: not finite, negative, beyond int64 (or float)
OUT_OF_RANGE = ["nan", "NaN", "inf", "-inf", "-1", "-0.5", "99999999999999999999", "1e400", "-1e400"]
#: keys a negative value is allowed for (a ROS Time may be negative) and keys that are no number
SIGNED, NOT_NUMBERS = {"image_stamp_ns", "measurements_stamp_ns", "prediction_stamp_ns"}, {"computed", "resolution"}


@settings(max_examples=300, deadline=None)
@given(any_status, st.data(), st.sampled_from(OUT_OF_RANGE))
def test_decode_rejects_a_value_out_of_range_naming_node_and_key(case, data, bad):
    rec = case[0]
    name, phase, values = c.encode_status(rec)
    numeric = [k for k in values if k not in FREE_TEXT | NOT_NUMBERS and not (k in SIGNED and bad.startswith("-")
                                                                               and "e" not in bad)]
    key = data.draw(st.sampled_from(numeric))
    values[key] = bad
    with pytest.raises(c.StatusError, match=re.escape(f"{name}: value '{key}' = ")):
        c.decode_status(name, phase, values)


@pytest.mark.parametrize("resolution, key", [("0x64", "width"), ("64x-2", "height"), ("64x99999", "height"),
                                             ("99999999999999999999x64", "width")])
def test_decode_rejects_an_impossible_resolution(resolution, key):
    with pytest.raises(c.StatusError, match=f"value '{key}' = "):
        c.decode_status("probemde/scene_publisher", "streaming", {"seed": "1", "view": "0", "resolution": resolution})


def test_records_refuse_values_out_of_range_when_built():
    with pytest.raises(c.StatusError, match="'simulated_s' = -1 is not a finite number in \\[0, 1e\\+09\\] s"):
        c.ArmStatus(phase="idle", probes=0, contacts=0, simulated_s=-1, compute_s=0.0)
    with pytest.raises(c.StatusError, match="'status_contact' = -2"):
        c.ArmStatus(phase="idle", probes=0, contacts=0, simulated_s=0.0, compute_s=0.0, outcomes={"contact": -2})
    with pytest.raises(c.StatusError, match="'seed' = 2147483648"):
        c.ScenePublisherStatus(seed=2**31, view=0, width=8, height=8)
    with pytest.raises(c.StatusError, match="'u_total' = nan"):
        c.ServerStatus(image_stamp_ns=1, measurements=0, measurements_stamp_ns=0, u_total=float("nan"),
                       predict_ms=1.0, computed=True)


def test_records_refuse_an_unknown_phase_or_a_prediction_phase_without_its_values():
    with pytest.raises(c.StatusError, match="phase 'busy'"):
        c.ArmStatus(phase="busy", probes=0, contacts=0, simulated_s=0.0, compute_s=0.0)
    with pytest.raises(c.StatusError, match="'probes' is missing"):
        c.PlannerStatus(phase="probing", strategy="random", iteration=1, planner_ms_total=0.0, budget=5)


# ----------------------------------------------------------------------------- reading messages

def diagnostic_array(*statuses):
    """A DiagnosticArray look-alike (as a bag decoder returns it)."""
    return SimpleNamespace(status=[SimpleNamespace(name=n, message=p, values=[SimpleNamespace(key=k, value=v)
                                                                                for k, v in vals.items()])
                                   for n, p, vals in statuses])


def test_status_records_skip_foreign_statuses_and_hand_bad_ones_to_the_callback():
    good = c.encode_status(c.ScenePublisherStatus(seed=200001, view=0, width=64, height=64))
    bad = ("probemde/mde_server", "predicted", {"image_stamp_ns": "soon"})
    errors = []
    records = status_records(diagnostic_array(("other_stack/camera", "ok", {}), bad, good), errors.append)
    assert records == [c.ScenePublisherStatus(seed=200001, view=0, width=64, height=64)]
    assert len(errors) == 1 and "probemde/mde_server" in str(errors[0]) and "image_stamp_ns" in str(errors[0])


def test_session_assembler_takes_records():
    from probemde_core.evaluation.session_record import SessionAssembler

    asm = SessionAssembler()
    asm.add_record(c.ScenePublisherStatus(seed=200003, view=0, width=4, height=4))
    asm.add_record(c.PlannerStatus(phase="waiting", strategy="random", iteration=0, planner_ms_total=0.0, budget=5))
    depth = np.full((4, 4), 0.02, np.float32)
    for kind in ("depth", "variance", "gradient"):
        asm.add_image(kind, 100, depth)
    snaps = asm.add_record(c.PlannerStatus(phase="done", strategy="random", iteration=1, planner_ms_total=1.0,
                                           budget=5, probes=5, measurements=4, prediction_stamp_ns=100,
                                           u_total=2e-6, reason="budget"))
    assert asm.seed == 200003 and asm.strategy == "random" and asm.done and asm.done_reason == "budget"
    assert len(snaps) == 1 and (snaps[0].probes, snaps[0].measurements) == (5, 4)
    assert math.isclose(snaps[0].prediction.u_total, 2e-6)


@pytest.mark.parametrize("k, size, match", [
    ([1e-300, 0, 31.5, 0, 40, 31.5, 0, 0, 1], (64, 64), "camera fx = 1e-300 is not a finite number in"),
    ([40, 0, 31.5, 0, float("nan"), 31.5, 0, 0, 1], (64, 64), "camera fy = nan"),
    ([-40, 0, 31.5, 0, 40, 31.5, 0, 0, 1], (64, 64), "camera fx = -40"),
    ([40, 0, float("inf"), 0, 40, 31.5, 0, 0, 1], (64, 64), "camera cx = inf"),
    ([40, 0, 31.5, 0, 40, 1e12, 0, 0, 1], (64, 64), "camera cy = 1000000000000.0"),
    ([40, 0, 31.5, 0, 40, 31.5, 0, 0, 1], (0, 64), "camera width = 0"),
    ([40, 0, 31.5, 0, 40, 31.5, 0, 0, 1], (64, 2**32 - 1), "camera height = 4294967295"),
    ([40, 0, 31.5], (64, 64), "k has 3 entries"),
])
def test_camera_info_with_an_implausible_camera_is_refused_naming_the_field(k, size, match):
    info = SimpleNamespace(width=size[0], height=size[1], k=k)
    with pytest.raises(ValueError, match=re.escape(match)):
        camera_from_info(info)
    good = SimpleNamespace(width=64, height=64, k=[40, 0, 31.5, 0, 40, 31.5, 0, 0, 1])
    assert camera_from_info(good) == PinholeCamera(64, 64, 40.0, 40.0, 31.5, 31.5)
