"""Touches never hurt: a dense cluster of exact touches must not make the shipped default's map run away.

The 2026-12-22 ensemble failed this (25 exact touches within a 5-pixel disc raised the depth by centimetres). Its
fine-tuned successor, with the touch correction, keeps the map within a small margin of the zero-touch one on
average; that 25 such touches improve it everywhere is not yet true where the variance is highest, and one cluster
on a depth edge (scene 100001) costs more with the correction than without (docs/BENCHMARKS.md, "Touches never
hurt").
"""
import numpy as np

from probemde_core.model.ensemble import Ensemble
from probemde_core.metrics import depth_metrics
from probemde_core.model.sparse import disc_indices
from probemde_core.sensing.ground_truth import GroundTruthSensor

#: validation scenes (config/dataset.yaml's val range)
SCENES = (100000, 100001, 100002)
#: how much 25 exact touches in a 5-px disc may raise the RMSE (on one disc; the mean over the discs) and any
#: pixel's depth over no touches [m]
RMSE_MARGIN_M = 1.0e-3
MEAN_RMSE_MARGIN_M = 0.25e-3
MAX_RISE_M = 20e-3


def test_25_exact_touches_within_a_5_pixel_disc_do_not_make_the_default_run_away():
    ensemble = Ensemble.load("standard", precision="fp32")
    w, h = ensemble.resolution
    world = GroundTruthSensor()
    changes = []
    for seed in SCENES:
        frame = world.render(seed, w, h)
        rgb, gt = np.asarray(frame.rgb), np.asarray(frame.depth, dtype=np.float64)
        none = ensemble.predict(rgb, np.zeros((0, 3)), gradient=False)
        valid = np.isfinite(gt) & (gt > 0)
        # where greedy variance goes first (the highest variance) and one random valid pixel
        rng = np.random.default_rng(seed)
        v, u = np.unravel_index(int(np.argmax(np.where(valid, none.variance, -np.inf))), gt.shape)
        r = int(rng.choice(np.flatnonzero(valid)))
        centres = [(int(u), int(v)), (r % w, r // w)]
        sets = []
        for c in centres:
            flat = disc_indices(gt, c, 25, 5.0, rng)
            assert len(flat) == 25
            sets.append(np.column_stack([flat % w, flat // w, gt.reshape(-1)[flat]]))
        rmse_none = depth_metrics(none.depth, gt)["rmse"]
        for c, pred in zip(centres, ensemble.predict_batch([rgb] * len(sets), sets, gradient=False)):
            rmse = depth_metrics(pred.depth, gt)["rmse"]
            rise = float(np.max(np.where(valid, pred.depth - none.depth, -np.inf)))
            where = f"scene {seed}, 25 touches around {c}"
            assert rmse <= rmse_none + RMSE_MARGIN_M, f"{where}: RMSE {rmse_none * 1e3:.2f} -> {rmse * 1e3:.2f} mm"
            changes.append(rmse - rmse_none)
            assert rise < MAX_RISE_M, f"{where}: the depth rose by {rise * 1e3:.1f} mm"
            assert pred.u_total < none.u_total, f"{where}: U_total grew ({none.u_total:.3e} -> {pred.u_total:.3e})"
    assert np.mean(changes) <= MEAN_RMSE_MARGIN_M, f"RMSE {np.mean(changes) * 1e3:+.2f} mm on average"
