"""The touch correction (model/touch_correction.py): each member moved toward the touches it was given, where they
are and as far as they justify; read from an ensemble's index, inside the differentiable path."""
import json

import numpy as np
import pytest
import torch

from probemde_core.errors import CheckpointError, ProbeMDEError
from probemde_core.model.ensemble import Ensemble
from probemde_core.model.map_sanity import map_sanity
from probemde_core.model.sparse import valid_pixels
from probemde_core.model.touch_correction import check_touch_correction, corrected_log_depth

H, W = 20, 30


def _one_touch(value: float = 0.5, at=(10, 12)):
    log_depth = torch.zeros(2, 1, H, W, dtype=torch.float64)
    log_depth[1] += 0.2                                           # a second member, shifted
    touched = torch.zeros(1, H, W, dtype=torch.bool)
    touched[0, at[0], at[1]] = True
    target = torch.full((1, H, W), value, dtype=torch.float64)
    return log_depth, target, touched


def test_a_lone_touch_moves_its_pixel_by_its_residual_over_one_plus_the_prior_and_fades_with_distance():
    log_depth, target, touched = _one_touch()
    out = corrected_log_depth(log_depth, target, touched, sigma_px=2.0, prior_touches=0.5)
    moved = out - log_depth
    for k, residual in enumerate((0.5, 0.3)):                     # each member by its own residual
        assert float(moved[k, 0, 10, 12]) == pytest.approx(residual / 1.5)
        assert float(moved[k, 0, 10, 14]) == pytest.approx(residual * np.exp(-0.5) / (np.exp(-0.5) + 0.5))
        assert abs(float(moved[k, 0, 0, 0])) < 1e-6 * residual   # far away: unchanged
    untouched = corrected_log_depth(log_depth, target, torch.zeros_like(touched), sigma_px=2.0, prior_touches=0.5)
    assert torch.equal(untouched, log_depth)


def test_a_dense_cluster_moves_its_pixels_nearly_all_the_way():
    log_depth = torch.zeros(1, 1, H, W, dtype=torch.float64)
    touched = torch.zeros(1, H, W, dtype=torch.bool)
    touched[0, 5:15, 5:15] = True
    target = torch.full((1, H, W), -0.4, dtype=torch.float64)
    out = corrected_log_depth(log_depth, target, touched, sigma_px=2.0, prior_touches=0.5)
    assert float(out[0, 0, 10, 10]) == pytest.approx(-0.4, abs=0.01)


def test_the_edge_aware_spread_does_not_carry_a_residual_across_a_depth_edge():
    log_depth = torch.zeros(1, 1, H, W, dtype=torch.float64)
    log_depth[..., 13:] = 1.0                                     # a step in the member's depth beside the touch
    touched = torch.zeros(1, H, W, dtype=torch.bool)
    touched[0, 10, 12] = True
    target = torch.full((1, H, W), 0.3, dtype=torch.float64)
    plain = corrected_log_depth(log_depth, target, touched, sigma_px=2.0, prior_touches=0.5) - log_depth
    aware = corrected_log_depth(log_depth, target, touched, sigma_px=2.0, prior_touches=0.5,
                                sigma_log_depth=0.1) - log_depth
    assert float(aware[0, 0, 10, 11]) == pytest.approx(float(plain[0, 0, 10, 11]))   # same side: as before
    assert float(plain[0, 0, 10, 13]) > 0.05 and abs(float(aware[0, 0, 10, 13])) < 1e-6


def test_a_cluster_counted_once_moves_the_map_around_it_as_one_touch_with_its_mean_residual():
    log_depth = torch.zeros(1, 1, H, W, dtype=torch.float64)
    cluster = torch.zeros(1, H, W, dtype=torch.bool)
    cluster[0, 9:12, 9:12] = True                                 # 9 touches, 3 px across
    target = torch.zeros(1, H, W, dtype=torch.float64)
    target[0, 9:12, 9:12] = torch.linspace(0.1, 0.5, 9, dtype=torch.float64).reshape(3, 3)
    lone = torch.zeros_like(cluster)
    lone[0, 10, 10] = True
    mean = torch.full_like(target, 0.3)
    kw = {"sigma_px": 8.0, "prior_touches": 0.5}
    once = corrected_log_depth(log_depth, target, cluster, clusters_count_once=True, **kw)
    as_one = corrected_log_depth(log_depth, mean, lone, **kw)
    many = corrected_log_depth(log_depth, target, cluster, **kw)
    far = (0, 0, 10, 28)                                          # 18 px from the cluster
    assert float(once[far]) == pytest.approx(float(as_one[far]), rel=0.1)      # about one touch
    assert float(many[far]) > 3 * float(once[far])                # counted 9 times, it carries its residual far


@pytest.mark.parametrize("record", [{"sigma_px": 2.0}, {"sigma_px": 0.0, "prior_touches": 0.5},
                                    {"sigma_px": float("nan"), "prior_touches": 0.5},
                                    {"sigma_px": 2.0, "prior_touches": True},
                                    {"sigma_px": 2.0, "prior_touches": 0.5, "radius": 3}, [2.0, 0.5],
                                    {"sigma_px": 2.0, "prior_touches": 0.5, "clusters_count_once": 1}])
def test_bad_records_are_refused_with_the_field_named(record):
    with pytest.raises(ProbeMDEError, match="touch_correction"):
        check_touch_correction(record, "here")


def test_the_index_record_is_read_checked_and_overridable(tmp_path):
    from probemde_core.model.ensemble import resolve_ensemble_dir
    import shutil

    d = tmp_path / "standard"
    shutil.copytree(resolve_ensemble_dir("standard"), d)
    idx = json.loads((d / "ensemble.json").read_text())
    record = {"sigma_px": 4.0, "prior_touches": 0.5, "sigma_log_depth": 0.1}
    (d / "ensemble.json").write_text(json.dumps({**idx, "touch_correction": record}))
    assert Ensemble.load(d).touch_correction == {**record, "clusters_count_once": False}
    assert Ensemble.load(d, touch_correction=False).touch_correction is None
    (d / "ensemble.json").write_text(json.dumps({**idx, "touch_correction": {"sigma_px": -1, "prior_touches": 1}}))
    with pytest.raises(CheckpointError, match="touch_correction.sigma_px"):
        Ensemble.load(d)


def test_the_corrected_ensemble_meets_its_touches_and_its_gradient_is_that_of_the_corrected_u(scene_128):
    rgb, gt, touches = scene_128
    plain = Ensemble.load("standard", precision="fp32", touch_correction=False)
    corrected = Ensemble.load("standard", precision="fp32",
                              touch_correction={"sigma_px": 4.0, "prior_touches": 0.5, "sigma_log_depth": 0.1})
    none_p, none_c = plain.predict(rgb, np.zeros((0, 3))), corrected.predict(rgb, np.zeros((0, 3)))
    assert np.array_equal(none_p.depth, none_c.depth) and np.array_equal(none_p.gradient, none_c.gradient)
    p, c = plain.predict(rgb, touches), corrected.predict(rgb, touches)
    u, v = touches[:, 0].astype(int), touches[:, 1].astype(int)
    miss_p = np.abs(np.log(p.depth[v, u] / touches[:, 2]))
    miss_c = np.abs(np.log(c.depth[v, u] / touches[:, 2]))
    assert np.median(miss_c) < 0.7 * np.median(miss_p)
    assert np.isfinite(c.gradient).all() and not np.array_equal(c.gradient, p.gradient)
    # what the networks said before the correction: the uncorrected ensemble's map, which the sanity figure reads
    assert p.network_depth is None and np.allclose(c.network_depth, p.depth, rtol=1e-5)
    assert map_sanity(c, none_c.u_total).touch_residual_median == pytest.approx(
        map_sanity(p, none_p.u_total).touch_residual_median, rel=1e-4)


@pytest.fixture(scope="module")
def scene_128():
    from probemde_core.sensing.ground_truth import GroundTruthSensor

    frame = GroundTruthSensor().render(100003, 128, 128)
    gt = np.asarray(frame.depth, np.float64)
    rng = np.random.default_rng(0)
    flat = rng.choice(valid_pixels(gt), 25, replace=False)
    return np.asarray(frame.rgb), gt, np.column_stack([flat % 128, flat // 128, gt.reshape(-1)[flat]])
