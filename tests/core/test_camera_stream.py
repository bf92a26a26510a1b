"""The moving camera (sim.camera_stream, sim.view_path, sim.stream_render): the pose along the lumen moves by
speed * dt and keeps clear of tissue, frames are pure functions of their time (rendered ahead in threads or not),
the fast surface renderer's depth agrees with the sphere tracer's, its rasterised first hits with Embree's, and bad
parameters get one line naming them."""
import threading

import numpy as np
import pytest

from probemde_core.sim.airway import AirwayScene
from probemde_core.sim.camera_stream import MovingCamera, RenderAhead
from probemde_core.sim.mesh_render import cast_rays
from probemde_core.sim.mesh_scene import MeshScene
from probemde_core.sim.scene import render_frame, scene_from_dict
from probemde_core.sim.stream_render import SurfaceRenderer
from probemde_core.sim.view_path import CAMERA_CLEARANCE_M

SEED = 100001
SPEED_M_S = 0.01


@pytest.fixture(scope="module")
def airway():
    return AirwayScene.from_seed(SEED)


@pytest.fixture(scope="module")
def mesh_camera(airway):
    """The fast renderer's camera at 48x48 (builds the airway's surface once for the module)."""
    return MovingCamera(airway, 48, 48, SPEED_M_S, "mesh")


def _start_m(scene: AirwayScene) -> np.ndarray:
    pose = scene.camera_to_world_mm
    pose[:3, 3] *= 1e-3
    return pose


def test_the_pose_moves_along_the_lumen_by_speed_times_dt(airway):
    cam = MovingCamera(airway, 32, 32, SPEED_M_S, "trace")
    path = cam.path
    assert path.length_m > 0.01, "a path of at least a centimetre down this airway"
    np.testing.assert_allclose(cam.pose_at(0.0), _start_m(airway), atol=1e-12)     # t = 0: the scene's own view
    dt = 0.05
    for t in (0.0, 0.3, 0.7):
        assert path.arc_at(cam.distance_at(t + dt)) - path.arc_at(cam.distance_at(t)) == pytest.approx(
            SPEED_M_S * dt, rel=1e-9)
        a, b = cam.pose_at(t), cam.pose_at(t + dt)
        assert np.linalg.norm(b[:3, 3] - a[:3, 3]) == pytest.approx(SPEED_M_S * dt, rel=0.05)
        assert (b[:3, 3] - a[:3, 3]) @ a[:3, 2] > 0.9 * SPEED_M_S * dt          # forward, where the camera looks
        np.testing.assert_allclose(b[:3, :3] @ b[:3, :3].T, np.eye(3), atol=1e-12)
    # out to the path's end, back to the start: a triangle wave of the distance travelled
    leg_s = path.length_m / SPEED_M_S
    np.testing.assert_allclose(cam.pose_at(2 * leg_s), cam.pose_at(0.0), atol=1e-9)
    np.testing.assert_allclose(cam.pose_at(leg_s + 0.2), cam.pose_at(leg_s - 0.2), atol=1e-9)
    # the camera keeps its clearance from the tissue all along
    positions = np.array([cam.pose_at(t)[:3, 3] for t in np.linspace(0.0, leg_s, 60)])
    clearance = airway.sdf_mm(positions * 1e3) * 1e-3
    assert clearance.min() >= CAMERA_CLEARANCE_M


def test_a_mesh_scenes_camera_moves_down_its_centreline_in_the_lumen():
    scene = MeshScene.from_seed(3, 0)
    cam = MovingCamera(scene, 32, 32, SPEED_M_S, "trace")
    assert cam.path.length_m > 0.02
    np.testing.assert_array_equal(cam.pose_at(0.0), scene.camera_to_world)
    poses = [cam.pose_at(t) for t in np.linspace(0.0, cam.path.length_m / SPEED_M_S, 40)]
    clearance = scene.airway_mesh.signed_distance_world(np.array([p[:3, 3] for p in poses]))
    assert clearance.min() >= CAMERA_CLEARANCE_M
    assert np.linalg.norm(poses[-1][:3, 3] - poses[0][:3, 3]) > 0.5 * cam.path.length_m


def test_today_s_renderer_at_t0_is_the_static_frame_to_the_last_bit(airway):
    cam = MovingCamera(airway, 32, 32, SPEED_M_S, "trace")
    static = render_frame(airway, 32, 32)
    first = cam.frame_at(0.0)
    np.testing.assert_array_equal(first.rgb, static.rgb)
    np.testing.assert_array_equal(first.depth, static.depth)
    moved = cam.frame_at(0.5)
    assert not np.array_equal(moved.rgb, static.rgb) and moved.scene.to_dict()["camera_pose"] != \
        airway.to_dict()["camera_pose"]


def test_frames_are_pure_functions_of_time_rendered_ahead_or_not(mesh_camera):
    ahead = RenderAhead(mesh_camera.frame_at, 0.1, clock=lambda: 0.0, ahead=2)    # a clock that stands still
    try:
        threaded = [ahead.next(timeout_s=30) for _ in range(3)]
    finally:
        ahead.close()
    assert [k for k, _ in threaded] == [0, 1, 2]                         # the ticks in order, none skipped
    for k, got in threaded:
        want = mesh_camera.frame_at(k * 0.1)
        np.testing.assert_array_equal(got.rgb, want.rgb)
        np.testing.assert_array_equal(got.depth, want.depth)
    assert not np.array_equal(threaded[0][1].depth, threaded[2][1].depth)   # the camera moved
    a, b = mesh_camera.frame_at(0.2), mesh_camera.frame_at(0.2)
    np.testing.assert_array_equal(a.rgb, b.rgb)                          # the same time, the same noise


def test_render_ahead_renders_for_the_tick_after_the_render_and_hands_out_the_newest_due():
    """A renderer slower than the ticks (a fake clock it advances by 2.5 ticks a frame): every render after the first
    is for the first tick after it is done, so the stream runs at the renderer's rate with no frame rendered in
    vain; take(k) gives the newest ready frame of a tick <= k and drops the older; a render's error reaches the
    caller."""
    now = [0.0]

    def render(t_s: float) -> float:
        now[0] += 0.25                                                   # 2.5 ticks of 0.1 s per frame
        return t_s

    ahead = RenderAhead(render, 0.1, clock=lambda: now[0], ahead=2)
    try:
        ticks = [ahead.next(timeout_s=10)[0] for _ in range(5)]
    finally:
        ahead.close()
    assert ticks == [0, 5, 8, 10, 13]                                    # done at 0.25, 0.5, 0.75, 1.0, 1.25 s

    third, release = threading.Event(), threading.Event()

    def held(t_s: float) -> float:
        now[0] += 0.25
        if len(calls) == 2:                                          # the third render waits, two frames ready
            third.set()
            release.wait(10)
        calls.append(t_s)
        return t_s

    now[0], calls = 0.0, []
    ahead = RenderAhead(held, 0.1, clock=lambda: now[0], ahead=3)
    try:
        assert third.wait(10)
        assert ahead.take(-1) is None                                    # nothing is due before its tick
        assert ahead.take(9)[0] == 5 and ahead.take(9) is None           # the newest due; tick 0's dropped
    finally:
        release.set()
        ahead.close()

    def fail(t_s: float):
        raise RuntimeError("renderer broke")

    broken = RenderAhead(fail, 0.1)
    with pytest.raises(RuntimeError, match="renderer broke"):
        broken.next(timeout_s=10)
    broken.close()


def test_the_surface_renderers_depth_agrees_with_the_sphere_tracer(airway, mesh_camera):
    """The stated tolerance: pixels valid in one are valid in the other (>= 99.5 %), |depth difference| median
    <= 0.02 mm and 99th percentile <= 0.5 mm (what differs more lies on silhouettes), tissue classes agree on
    >= 99 %, and noise-free images differ by <= 3 grey levels on average."""
    trace = MovingCamera(airway, 48, 48, SPEED_M_S, "trace")
    for t in (0.0, 0.6):
        ref, got = trace.frame_at(t), mesh_camera.frame_at(t)
        a, b = np.isfinite(ref.depth), np.isfinite(got.depth)
        assert (a == b).mean() >= 0.995
        diff = np.abs(ref.depth - got.depth)[a & b]
        assert np.median(diff) <= 2e-5 and np.percentile(diff, 99) <= 5e-4, (np.median(diff), diff.max())
        assert (ref.tissue == got.tissue).mean() >= 0.99
    quiet = scene_from_dict({**airway.to_dict(), "sensor_noise": 0.0})
    ref, got = (MovingCamera(quiet, 48, 48, SPEED_M_S, r).frame_at(0.6) for r in ("trace", "mesh"))
    assert np.abs(ref.rgb.astype(int) - got.rgb).mean() <= 3.0


def test_the_rasterised_first_hits_are_embrees_ray_casts():
    scene = MeshScene.from_seed(3, 0)
    renderer = SurfaceRenderer(scene, 64, 48)
    pose = scene.camera_to_world
    t, face, _, _ = renderer.first_hits(pose)
    t_ref, face_ref, _, _ = cast_rays(scene.airway_mesh, pose[:3, 3], renderer.d_cam @ pose[:3, :3].T)
    assert (face == face_ref).mean() >= 0.999 and (face >= 0).all()
    np.testing.assert_allclose(t, t_ref, atol=1e-6)
    frame = renderer.render(pose)
    np.testing.assert_allclose(frame.depth, scene.render(64, 48).depth, atol=1e-6)


@pytest.mark.parametrize("kwargs, message", [
    ({"speed_m_s": -0.01}, "camera_speed_m_s"),
    ({"speed_m_s": 2.0}, "camera_speed_m_s"),
    ({"speed_m_s": float("nan")}, "camera_speed_m_s"),
    ({"renderer": "raytrace"}, "camera_renderer"),
])
def test_bad_parameters_get_one_line_naming_them(airway, kwargs, message):
    with pytest.raises(ValueError, match=message) as err:
        MovingCamera(airway, 16, 16, **{"speed_m_s": SPEED_M_S, **kwargs})
    assert "\n" not in str(err.value)


def test_a_scene_without_a_view_path_cannot_move():
    class Still:
        kind = "still"

    with pytest.raises(ValueError, match="no view path"):
        MovingCamera(Still(), 16, 16, SPEED_M_S)
