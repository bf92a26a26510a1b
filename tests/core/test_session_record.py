"""The session record: planner status paired with the prediction and ground truth of the stamp it names."""
import numpy as np

from probemde_core.wire.contract import PlannerStatus, ServerStatus
from probemde_core.evaluation.session_record import SessionAssembler, scene_result


def test_figure_gets_a_camera_image_that_arrived_after_the_snapshot():
    asm = SessionAssembler(expect_ground_truth=True)
    depth = np.full((4, 4), 0.02, np.float32)
    for kind in ("depth", "variance", "gradient", "ground_truth"):
        asm.add_image(kind, 100, depth)
    snaps = asm.add_record(PlannerStatus(phase="done", strategy="probemde", iteration=0, planner_ms_total=0.0,
                                         budget=0, probes=0, measurements=0, prediction_stamp_ns=100,
                                         u_total=1e-6, reason="budget"))
    assert len(snaps) == 1 and snaps[0].rgb is None and snaps[0].metrics is not None
    assert scene_result(asm).rgb is None
    rgb = np.zeros((4, 4, 3), np.uint8)
    asm.add_image("rgb", 250, rgb)                 # a later frame of the same static scene
    scene = scene_result(asm)
    assert scene.rgb is rgb and scene.depth_gt is not None and scene.runs["probemde"].predictions


def _server(stamp: int, computed: bool, measurements: int = 0) -> ServerStatus:
    return ServerStatus(image_stamp_ns=stamp, measurements=measurements, measurements_stamp_ns=0, u_total=1e-6,
                        predict_ms=1.0 if computed else 0.0, computed=computed)


def _planner_done(stamp: int) -> PlannerStatus:
    return PlannerStatus(phase="done", strategy="probemde", iteration=0, planner_ms_total=0.0, budget=0, probes=0,
                         measurements=0, prediction_stamp_ns=stamp, u_total=1e-6, reason="budget")


def test_a_lost_prediction_image_is_taken_from_a_later_frame_that_reused_it():
    """A starved reader may lose the depth of the very frame the planner named; the server answered later frames
    with the same (cached) prediction, so theirs stand in -- but never a later, recomputed one."""
    depth = np.full((4, 4), 0.02, np.float32)
    for later_computed, resolves in ((False, True), (True, False)):
        asm = SessionAssembler(expect_ground_truth=True)
        asm.add_image("ground_truth", 100, depth)
        for stamp, computed in ((100, True), (200, later_computed)):
            asm.add_record(_server(stamp, computed))
        asm.add_image("variance", 100, depth)       # the depth and gradient of frame 100 were lost
        for kind in ("depth", "variance", "gradient"):
            asm.add_image(kind, 200, depth * 2)
        snaps = asm.add_record(_planner_done(100))
        assert bool(snaps) == resolves and asm.done == resolves
        if resolves:
            assert snaps[0].stamp_ns == 100 and np.allclose(snaps[0].prediction.depth, 0.04)
