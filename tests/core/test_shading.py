"""The compiled shading: its tabulated sine, and the shading of points lit from the camera."""
import numpy as np

from probemde_core.sim import shading
from probemde_core.sim.airway_render import render_views
from probemde_core.sim.airway import AirwayScene


def test_the_tabulated_sine_is_within_its_stated_error_at_any_phase():
    x = np.random.default_rng(0).uniform(-2000.0, 2000.0, 20000)      # the waves' phases reach ~+-1000 rad
    got = np.array([shading._sin(v) for v in x])
    assert np.abs(got - np.sin(x)).max() < 3e-7


def test_light_falls_off_with_the_square_of_the_distance_to_the_camera():
    """The same surface point seen along the same ray from twice as far gets a quarter of the radiance."""
    scene = AirwayScene.from_seed(3)
    frame = render_views([scene], 16, 16)[0]
    cam, pose = frame.camera, scene.camera_to_world_mm
    v, u = np.nonzero(np.isfinite(frame.depth))
    surface = cam.back_project(np.column_stack([u, v]).astype(float), frame.depth[v, u].astype(float)) * 1e3
    surface = surface @ pose[:3, :3].T + pose[:3, 3]                      # world, mm
    rays = surface - pose[:3, 3]
    t = np.linalg.norm(rays, axis=1)
    dirs = rays / t[:, None]
    params = shading.pack_shading(scene.params)
    radiance, tissue = shading.shade_hits(scene.field, params, surface - dirs * t[:, None], dirs, t)
    farther, tissue2 = shading.shade_hits(scene.field, params, surface - dirs * 2 * t[:, None], dirs, 2 * t)
    assert (t > 1.0).all() and (radiance > 0).all() and np.isin(tissue, (1, 2)).all()
    np.testing.assert_allclose(farther, radiance / 4, rtol=1e-9)
    assert np.array_equal(tissue, tissue2)
