"""The session record: planner status paired with the prediction and ground truth of the stamp it names."""
import numpy as np

from probemde_core.contract import PlannerStatus
from probemde_core.session_record import SessionAssembler, scene_result


def test_figure_gets_a_camera_image_that_arrived_after_the_snapshot():
    asm = SessionAssembler(expect_ground_truth=True)
    depth = np.full((4, 4), 0.02, np.float32)
    for kind in ("depth", "variance", "gradient", "ground_truth"):
        asm.add_image(kind, 100, depth)
    snaps = asm.add_record(PlannerStatus(phase="done", strategy="probemde", iteration=0, planner_ms_total=0.0,
                                         budget=0, probes=0, measurements=0, prediction_stamp_ns=100,
                                         u_total=float("nan"), reason="budget"))
    assert len(snaps) == 1 and snaps[0].rgb is None and snaps[0].metrics is not None
    assert scene_result(asm).rgb is None
    rgb = np.zeros((4, 4, 3), np.uint8)
    asm.add_image("rgb", 250, rgb)                 # a later frame of the same static scene
    scene = scene_result(asm)
    assert scene.rgb is rgb and scene.depth_gt is not None and scene.runs["probemde"].predictions
