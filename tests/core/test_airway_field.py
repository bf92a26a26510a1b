"""The compiled airway field and its sphere tracer: the same world as the eager torch renderer it replaced,
the tabulated z terms equal the exact ones, and the threaded paths equal the serial one."""
import threading
from pathlib import Path

import numpy as np
import pytest

from probemde_core.sim import airway_field as af
from probemde_core.sim.airway_render import render_views
from probemde_core.sim.airway import AirwayScene

#: Frames and distances of the eager torch renderer (commit df13117, the last before the compiled field),
#: 64x64; see tests/core/data/README.md.
REFERENCE = Path(__file__).parent / "data" / "render_reference_df13117.npz"


@pytest.fixture(scope="module")
def reference():
    return np.load(REFERENCE)


def test_frames_equal_those_of_the_torch_renderer(reference):
    """Depth within 10 um where both hit (the trace stops within 4 um + 0.05 % of the surface), the same valid
    pixels and tissue classes, RGB within one grey level."""
    for seed, view in reference["cases"]:
        frame = render_views([AirwayScene.from_seed(int(seed), int(view))], 64, 64)[0]
        old = reference[f"depth_{seed}_{view}"]
        assert np.array_equal(np.isfinite(frame.depth), np.isfinite(old)), (seed, view)
        ok = np.isfinite(old)
        assert np.abs(frame.depth[ok] - old[ok]).max() < 10e-6, (seed, view)
        assert np.abs(frame.rgb.astype(int) - reference[f"rgb_{seed}_{view}"]).max() <= 1, (seed, view)
        assert np.array_equal(frame.tissue, reference[f"tissue_{seed}_{view}"]), (seed, view)


def test_signed_distance_and_camera_pose_equal_the_torch_field(reference):
    for seed in (3, 200000):
        scene = AirwayScene.from_seed(seed)
        assert np.array_equal(scene.camera_to_world_mm, reference[f"pose_{seed}"])
        d = scene.signed_distance(reference[f"points_{seed}"])
        np.testing.assert_allclose(d, reference[f"sdf_{seed}"], atol=1e-7)      # 0.1 um (float32 before)


def test_the_tabulated_z_terms_equal_the_exact_field():
    rng = np.random.default_rng(1)
    for seed in (0, 7, 100002):
        scene = AirwayScene.from_seed(seed)
        exact = scene.field._replace(along=np.zeros((1, 4)))       # a table that covers no z: exact everywhere
        q = np.column_stack([rng.uniform(-12, 12, (20000, 2)),
                             rng.uniform(af.ALONG_FROM_MM - 5, scene.params["length_mm"] + 70, 20000)])
        np.testing.assert_allclose(af.field_sdf(scene.field, q), af.field_sdf(exact, q), atol=1e-3)   # mm: 1 um
        for a, b in zip(af.field_components(scene.field, q), af.field_components(exact, q)):
            np.testing.assert_allclose(a, b, atol=1e-3)


def test_threaded_batches_equal_the_serial_path_even_from_several_threads():
    scene = AirwayScene.from_seed(4)
    q = np.random.default_rng(2).normal(size=(3 * af.PARALLEL_MIN_POINTS, 3)) * 4 + [0, 0, 30]
    serial = np.concatenate([af.field_sdf(scene.field, part) for part in np.array_split(q, 8)])  # below the limit
    results = [None] * 4

    def work(k: int) -> None:
        results[k] = af.field_sdf(scene.field, q)

    threads = [threading.Thread(target=work, args=(k,)) for k in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    for r in results:
        assert np.array_equal(r, serial)


def test_normals_are_the_unit_gradient_of_the_field():
    scene = AirwayScene.from_seed(6)
    frame = render_views([scene], 24, 24)[0]
    cam = frame.camera
    v, u = np.nonzero(np.isfinite(frame.depth))
    pts = cam.back_project(np.column_stack([u, v]).astype(float), frame.depth[v, u].astype(float))
    pose = scene.camera_to_world_mm
    world = pts * 1e3 @ pose[:3, :3].T + pose[:3, 3]
    n = af.field_normals(scene.field, world)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-9)
    h = 1e-4
    grad = np.stack([af.field_sdf(scene.field, world + h * e) - af.field_sdf(scene.field, world - h * e)
                     for e in np.eye(3)], 1) / (2 * h)
    grad /= np.linalg.norm(grad, axis=1, keepdims=True)
    assert np.median(np.sum(n * grad, axis=1)) > 0.999       # same direction (0.03 mm vs 0.1 um stencils)


def test_a_ray_stopped_short_of_the_tissue_is_no_hit_and_a_full_one_hits():
    scene = AirwayScene.from_seed(8)
    pose = scene.camera_to_world_mm
    origin, forward = pose[:3, 3][None], pose[:3, 2][None]
    t, hit = af.trace_rays(scene.field, origin, forward, np.array([0.5]), 160, 0.8)   # the camera has 1.5 mm clear
    assert not hit[0] and t[0] > 0.5
    t, hit = af.trace_rays(scene.field, origin, forward, np.array([150.0]), 160, 0.8)
    assert hit[0] and abs(af.field_sdf(scene.field, origin + t[0] * forward)[0]) < 0.004 + 5e-4 * t[0]
