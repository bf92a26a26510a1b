"""Procedural airway scenes: determinism, serialisation, geometry and rendering."""
import json
import re

import numpy as np
import pytest
import torch

from probemde_core.errors import SceneError
from probemde_core.sim.scene import render_frame
from probemde_core.sim.airway_render import FAR_LIMIT_M, render_views
from probemde_core.sim.airway import AirwayScene


@pytest.fixture(scope="module")
def frame():
    return render_frame(AirwayScene.from_seed(200003), 64, 48)


def test_same_seed_same_scene_and_pixels():
    a, b = AirwayScene.from_seed(11, 2), AirwayScene.from_seed(11, 2)
    assert a.to_dict() == b.to_dict()
    fa, fb = render_frame(a, 40, 32), render_frame(b, 40, 32)
    assert np.array_equal(fa.rgb, fb.rgb)
    assert np.array_equal(fa.depth, fb.depth, equal_nan=True)


def test_views_share_geometry_but_not_pose():
    a, b = AirwayScene.from_seed(11, 0), AirwayScene.from_seed(11, 1)
    assert a.params["radius_mm"] == b.params["radius_mm"]
    assert a.params["tumours"] == b.params["tumours"]
    assert not np.allclose(a.camera_to_world_mm, b.camera_to_world_mm)


def test_scene_parameters_span_the_specified_ranges():
    radii = [AirwayScene.from_seed(s).params["radius_mm"] for s in range(40)]
    assert 6.0 <= min(radii) < 7.5 and 9.5 < max(radii) <= 11.0
    assert all(1 <= len(AirwayScene.from_seed(s).params["tumours"]) <= 3 for s in range(40))


def test_json_round_trip_rebuilds_the_identical_world():
    scene = AirwayScene.from_seed(42, 3)
    again = AirwayScene.from_json(json.dumps(scene.to_dict()))
    pts = np.random.default_rng(0).normal(0, 0.01, (200, 3)) + [0, 0, 0.03]
    assert np.array_equal(scene.signed_distance(pts), again.signed_distance(pts))
    assert np.array_equal(render_frame(scene, 32, 32).rgb, render_frame(again, 32, 32).rgb)


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d.pop("radius_mm"), "lacks radius_mm"),
    (lambda d: d.update(radius_mm=100.0), "radius_mm"),
    (lambda d: d.update(version=99), "version"),
    (lambda d: d.update(camera_pose=[[1, 2], [3, 4]]), "camera_pose"),
    (lambda d: d.update(tumours=[[1.0, 2.0]]), "tumour"),
    # wrong types that once killed the arm driver or its next probe (issue 13)
    (lambda d: d.update(branch_length_mm="abc"), "'branch_length_mm'='abc' must be a finite number"),
    (lambda d: d.update(radius_wave="abc"), "'radius_wave'='abc' must be a list of 3 finite numbers"),
    (lambda d: d.update(taper=float("nan")), "'taper'=nan must be a finite number"),
    (lambda d: d.update(mucosa_rgb=[0.5, 0.5, "x"]), "'mucosa_rgb'"),
    (lambda d: d.update(seed=True), "'seed' = True is not an integer from 0 to 2147483647"),
    (lambda d: d.update(tumours=[["x"] * 15]), "tumour"),
    # non-finite, negative, huge (issue 36): refused before any field is used
    (lambda d: d["camera_pose"][0].__setitem__(3, float("nan")), "camera_pose must be a 4x4 rigid transform of finite"),
    (lambda d: d["camera_pose"][2].__setitem__(3, 1e9), "camera_pose translation"),
    (lambda d: d["camera_pose"][3].__setitem__(0, 1.0), "camera_pose must be a 4x4 rigid transform"),
    (lambda d: d.update(seed=10**30), "'seed' = 1000000000000000000000000000000 is not an integer from 0"),
    (lambda d: d.update(view=-1), "'view' = -1 is not an integer"),
    (lambda d: d.update(noise_seed=2**63), "'noise_seed'"),
    (lambda d: d.update(shininess=10**400), re.escape("'shininess'=1000000000000000000000000000000000000... must be")),
    (lambda d: d.update(sensor_noise=-1.0), re.escape("'sensor_noise'=-1.0 must be a finite number in [0, 0.5]")),
    (lambda d: d.update(exposure=float("inf")), "'exposure'=inf is outside"),
    (lambda d: d.update(tumour_rgb=[0.5, 0.5, -float("inf")]), "'tumour_rgb'"),
    (lambda d: d["bend"][1].__setitem__(0, 0.0), re.escape("wavelengths in [1, 10000] mm")),
    (lambda d: d["tumours"][0].__setitem__(2, 1e30), "each tumour needs 15 finite numbers within"),
])
def test_corrupt_scene_dict_is_rejected_with_a_clear_error(mutate, message):
    d = AirwayScene.from_seed(1).to_dict()
    mutate(d)
    with pytest.raises(SceneError, match=message):
        AirwayScene.from_dict(d)


def test_invalid_json_and_negative_seed():
    with pytest.raises(SceneError, match="not valid JSON"):
        AirwayScene.from_json("{radius")
    with pytest.raises(SceneError, match="non-negative"):
        AirwayScene.from_seed(-1)


def test_frame_contract(frame):
    assert frame.rgb.shape == (48, 64, 3) and frame.rgb.dtype == np.uint8
    assert frame.depth.shape == (48, 64) and frame.depth.dtype == np.float32
    assert frame.camera.width == 64 and frame.camera.height == 48
    valid = np.isfinite(frame.depth)
    assert valid.mean() > 0.97, "nearly every pixel should see tissue within range"
    assert 0.001 < np.nanmin(frame.depth) and np.nanmax(frame.depth) <= FAR_LIMIT_M


def test_image_is_a_lit_textured_airway_not_a_flat_pattern(frame):
    lum = frame.rgb.astype(float).mean(axis=2)
    assert 20 < lum.mean() < 235
    assert lum.std() > 10
    # inverse-square falloff: the nearest tenth of pixels is brighter than the farthest tenth
    near = frame.depth < np.nanquantile(frame.depth, 0.1)
    far = frame.depth > np.nanquantile(frame.depth, 0.9)
    assert lum[near].mean() > lum[far].mean() + 20
    # mucosa is reddish
    assert frame.rgb[..., 0].mean() > frame.rgb[..., 2].mean()


def test_exposure_is_randomised_per_view_independently_of_geometry():
    exposures = [AirwayScene.from_seed(7, v).params["exposure"] for v in range(12)]
    assert max(exposures) / min(exposures) > 1.5


def test_signed_distance_agrees_with_rendered_depth(frame):
    scene = AirwayScene.from_seed(200003)
    cam = frame.camera
    rng = np.random.default_rng(1)
    uv = np.stack([rng.integers(0, 64, 50), rng.integers(0, 48, 50)], 1)
    z = frame.depth[uv[:, 1], uv[:, 0]].astype(np.float64)
    ok = np.isfinite(z)
    uv, z = uv[ok], z[ok]
    before = scene.signed_distance(cam.back_project(uv, z * 0.9))
    at = scene.signed_distance(cam.back_project(uv, z))
    behind = scene.signed_distance(cam.back_project(uv, z * 1.1))
    assert (before > 0).all(), "points short of the surface are in free space"
    assert np.abs(at).max() < 2e-4, "surface points are on the zero level set (within 0.2 mm)"
    assert (behind < 0).mean() > 0.9, "points past the surface are inside tissue"


def test_signed_distance_accepts_torch_and_keeps_shape():
    scene = AirwayScene.from_seed(5)
    pts = torch.zeros(4, 5, 3, dtype=torch.float32)
    d = scene.signed_distance(pts)
    assert isinstance(d, torch.Tensor) and d.shape == (4, 5) and d.dtype == torch.float32
    assert (d > 0.0015).all(), "the camera sits in free space with clearance"


def test_batched_views_equal_single_renders():
    views = [AirwayScene.from_seed(3, v) for v in range(3)]
    batched = render_views(views, 24, 20)
    for view, frame in zip(views, batched):
        single = render_frame(view, 24, 20)
        assert np.array_equal(single.rgb, frame.rgb)
        np.testing.assert_allclose(single.depth, frame.depth, atol=1e-6)
    with pytest.raises(ValueError, match="one airway"):
        render_views([AirwayScene.from_seed(3), AirwayScene.from_seed(4)], 8, 8)


def test_tumour_is_labelled_and_often_visible():
    seen = [np.mean(render_frame(AirwayScene.from_seed(s), 32, 32).tissue == 2) for s in range(200000, 200008)]
    assert sum(f > 0.01 for f in seen) >= 5
