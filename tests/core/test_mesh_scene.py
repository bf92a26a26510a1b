"""Mesh airway scenes: loading STL/OBJ/PLY with units and frames, one-line errors for bad meshes, the description's
round trip and hash check, the ray-cast depth against the procedural airway's own sphere tracer, the exact signed
distance, and the centreline of the branching sample."""
import hashlib
import json
import shutil

import numpy as np
import pytest
import torch
import trimesh

from probemde_core.errors import SceneError
from probemde_core.sim import mesh_scene  # noqa: F401  (registers the 'mesh' scene source)
from probemde_core.sim import sample_meshes as sm
from probemde_core.sim.airway import AirwayScene
from probemde_core.sim.centreline import camera_path, lumen_graph, waypoints_from_file
from probemde_core.sim.mesh import load_airway_mesh
from probemde_core.sim.mesh_scene import MeshScene
from probemde_core.sim.scene import scene_class, scene_from_dict


@pytest.fixture(scope="module")
def coarse_branching():
    return sm.branching_airway_mesh(pitch_mm=1.2)


@pytest.fixture(scope="module")
def branching():
    return load_airway_mesh(sm.BRANCHING_MESH_PATH, frame="RAS")


def _box_file(tmp_path, name, extents, corner, scale=1.0):
    """A closed box (normals out of it) with its lower corner at ``corner``, written at ``scale``."""
    box = trimesh.creation.box(extents=extents)
    box.apply_translation(np.asarray(corner, float) + np.asarray(extents, float) / 2)
    box.apply_scale(scale)
    path = tmp_path / name
    box.export(path)
    return path


def test_stl_obj_and_ply_of_one_mesh_load_the_same_geometry(tmp_path, coarse_branching):
    for ext in ("ply", "stl", "obj"):
        coarse_branching.export(tmp_path / f"b.{ext}")
    meshes = [load_airway_mesh(tmp_path / f"b.{ext}", frame="RAS") for ext in ("ply", "stl", "obj")]
    ref = np.sort(np.round(coarse_branching.vertices * 1e-3, 7), axis=0)          # mm -> m
    for m in meshes:
        assert len(m.mesh.faces) == len(coarse_branching.faces)
        np.testing.assert_allclose(np.sort(m.mesh.vertices, axis=0), ref, atol=1e-7)
        assert m.mesh.is_watertight and m.mesh.volume > 0                     # normals out of the air
        assert m.mesh.volume == pytest.approx(coarse_branching.volume * 1e-9, rel=1e-5)
    # only the PLY carries the face colours that mark the tumour
    assert (meshes[0].labels == 2).sum() == (coarse_branching.visual.face_colors[:, 1] == 40).sum() > 0
    assert (meshes[1].labels == 1).all()


def test_a_loaded_file_is_parsed_once_and_hashed(tmp_path, coarse_branching):
    coarse_branching.export(tmp_path / "b.ply")
    a, b = load_airway_mesh(tmp_path / "b.ply"), load_airway_mesh(tmp_path / "b.ply")
    assert a is b and a.sha256 == hashlib.sha256((tmp_path / "b.ply").read_bytes()).hexdigest()


@pytest.mark.parametrize("units, scale, frame, expected", [
    ("mm", 1.0, "RAS", (0.010, 0.020, 0.030)),
    ("m", 1e-3, "RAS", (0.010, 0.020, 0.030)),
    ("mm", 1.0, "LPS", (-0.010, -0.020, 0.030)),
])
def test_units_and_frame_put_a_known_corner_where_expected(tmp_path, units, scale, frame, expected):
    path = _box_file(tmp_path, "box.stl", (20.0, 20.0, 60.0), (10.0, 20.0, 30.0), scale)
    m = load_airway_mesh(path, units=units, frame=frame)
    corner = np.array(expected)
    assert np.linalg.norm(m.mesh.vertices - corner, axis=1).min() < 1e-9
    assert m.mesh.volume == pytest.approx(20 * 20 * 60 * 1e-9, rel=1e-9)       # still out of the air (mirrored too)


def _write(tmp_path, name, text):
    (tmp_path / name).write_text(text)
    return tmp_path / name


@pytest.mark.parametrize("make, kwargs, message", [
    (lambda d: d / "missing.stl", {}, "does not exist"),
    (lambda d: _write(d, "notes.txt", "hello"), {}, "not STL, OBJ or PLY"),
    (lambda d: _write(d, "junk.ply", "this is no mesh\n" * 3), {}, "not a readable mesh"),
    (lambda d: _write(d, "empty.obj", "# nothing\n"), {}, "no triangles"),
    (lambda d: _write(d, "flat.obj", "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n"), {}, "degenerate"),
    (lambda d: _box_file(d, "box.stl", (20, 20, 60), (0, 0, 0)), {"max_triangles": 10}, "more than the 10"),
    (lambda d: _box_file(d, "box_m.stl", (20, 20, 60), (0, 0, 0), 1e-3), {"units": "mm"}, "pass --mesh-units m"),
    (lambda d: _box_file(d, "box_mm.stl", (20, 20, 60), (0, 0, 0)), {"units": "m"}, "pass --mesh-units mm"),
])
def test_bad_meshes_get_one_line_naming_the_problem(tmp_path, make, kwargs, message):
    with pytest.raises(SceneError, match=message) as err:
        load_airway_mesh(make(tmp_path), **kwargs)
    assert "\n" not in str(err.value)


def test_a_camera_outside_the_lumen_is_refused(tmp_path):
    box = _box_file(tmp_path, "box.stl", (20, 20, 60), (0, 0, 0))
    outside = _write(tmp_path, "w.csv", "x,y,z,dx,dy,dz\n50,50,80,0,0,1\n")     # mm: beyond the box
    with pytest.raises(SceneError, match="no camera place"):
        MeshScene.from_mesh(box, waypoints=outside)
    d = MeshScene.from_seed(0).to_dict()
    for row, value in enumerate((0.0, 0.012, 0.06)):          # 12 mm from the trachea's axis: 4 mm into its wall
        d["camera_pose"][row][3] = value
    with pytest.raises(SceneError, match="in tissue"):
        MeshScene.from_dict(d)


def _cut(path, keep):
    """The shipped branching airway without the faces whose centres (mm) fail ``keep``: an open surface."""
    mesh = trimesh.load(sm.BRANCHING_MESH_PATH, force="mesh")
    mesh.submesh([np.flatnonzero(keep(mesh.triangles_center))], append=True).export(path)
    return path


def test_a_hole_the_camera_cannot_see_is_tolerated_and_one_it_could_is_refused(tmp_path):
    # the trachea's top cut off: cameras look down the tree, away from it, and see no hole
    behind = MeshScene.from_mesh(_cut(tmp_path / "top_open.ply", lambda c: c[:, 2] < 60.0), seed=1, frame="RAS")
    assert np.isfinite(behind.render(48, 48).depth).all()
    # every bronchus cut below the carina: whatever looks down the trachea sees out through them
    open_below = _cut(tmp_path / "bronchi_open.ply", lambda c: c[:, 2] > -5.0)
    with pytest.raises(SceneError, match="sees out through a hole"):
        MeshScene.from_mesh(open_below, seed=1, frame="RAS")
    closed = MeshScene.from_seed(1).to_dict()      # a recorded view down the trachea, rebuilt on the open mesh
    closed.update(mesh=str(open_below), sha256=hashlib.sha256(open_below.read_bytes()).hexdigest(), frame="RAS")
    closed["camera_pose"] = [[1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.03],
                             [0.0, 0.0, 0.0, 1.0]]              # on the trachea's axis 30 mm above the carina, down
    with pytest.raises(SceneError, match="sees out through a hole"):
        MeshScene.from_dict(closed)


def test_description_round_trip_renders_the_identical_image():
    scene = MeshScene.from_seed(5, 2)
    d = json.loads(json.dumps(scene.to_dict()))
    assert d["kind"] == "mesh" and d["mesh"] == "sample:branching_airway.ply" and len(d["sha256"]) == 64
    again = scene_from_dict(d)
    assert isinstance(again, MeshScene) and scene_class("mesh") is MeshScene and again.to_dict() == scene.to_dict()
    a, b = scene.render(40, 32), again.render(40, 32)
    assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth, b.depth, equal_nan=True)
    assert a.rgb.shape == (32, 40, 3) and a.depth.dtype == np.float32 and np.isin(a.tissue, (1, 2)).all()
    assert MeshScene.from_seed(5, 3).to_dict()["camera_pose"] != d["camera_pose"]


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d.update(exposure=float("nan")), "exposure"),
    (lambda d: d.update(fov_deg=500.0), "fov_deg"),
    (lambda d: d.update(mucosa_rgb=[0.5, 2.0, 0.1]), "mucosa_rgb"),
    (lambda d: d.pop("camera_pose"), "lacks camera_pose"),
    (lambda d: d["camera_pose"][0].__setitem__(0, 3.0), "rigid"),
    (lambda d: d.update(units="inch"), "units"),
    (lambda d: d.update(sha256="0" * 64), "changed"),
])
def test_corrupt_descriptions_are_refused(mutate, message):
    d = MeshScene.from_seed(1).to_dict()
    mutate(d)
    with pytest.raises(SceneError, match=message):
        MeshScene.from_dict(d)


def test_a_changed_mesh_file_is_refused(tmp_path):
    path = tmp_path / "airway.ply"
    shutil.copy(sm.BRANCHING_MESH_PATH, path)
    d = MeshScene.from_mesh(path, seed=3).to_dict()
    assert d["mesh"] == str(path.resolve())
    with path.open("ab") as fh:
        fh.write(b"\0")
    with pytest.raises(SceneError, match="has changed since the scene was made"):
        MeshScene.from_dict(d)


def test_mesh_depth_equals_the_procedural_tracer_on_its_own_marching_cubes_surface(tmp_path):
    """The procedural airway's sphere-traced depth against the ray-cast depth of a marching-cubes surface of the same
    field (0.3 mm voxels, cropped to what the camera sees), from the same camera pose."""
    size = 48
    airway = AirwayScene.from_seed(3)
    ref = airway.render(size, size)
    cam, pose = ref.camera, airway.camera_to_world_mm
    v, u = np.nonzero(np.isfinite(ref.depth))
    seen = cam.back_project(np.column_stack([u, v]).astype(float), ref.depth[v, u].astype(float)) * 1e3
    seen = np.vstack([seen @ pose[:3, :3].T + pose[:3, 3], pose[:3, 3]])
    sm.procedural_airway_mesh(3, 0.3, (seen.min(0) - 1.5, seen.max(0) + 1.5)).export(tmp_path / "p.ply")
    camera_pose = pose.copy()
    camera_pose[:3, 3] *= 1e-3
    d = {**MeshScene.from_mesh(tmp_path / "p.ply", seed=3, frame="RAS").to_dict(), "camera_pose": camera_pose.tolist(),
         "fov_deg": airway.params["fov_deg"]}
    got = MeshScene.from_dict(d).render(size, size)
    a, b = np.isfinite(ref.depth), np.isfinite(got.depth)
    assert (a == b).mean() >= 0.99 and a.mean() > 0.9
    both = a & b
    assert np.median(np.abs(ref.depth[both] - got.depth[both])) <= 0.1e-3
    assert (ref.tissue == got.tissue).mean() > 0.98                         # tumour faces labelled where it is


def test_signed_distance_is_exact_and_positive_in_the_lumen(branching):
    scene = MeshScene.from_seed(2)
    rng = np.random.default_rng(0)
    near = branching.mesh.sample(400, seed=1) + rng.normal(0, 1.5e-3, (400, 3))   # world, m
    pose = scene.camera_to_world
    cam_pts = (near - pose[:3, 3]) @ pose[:3, :3]                                # to camera_optical
    sd = scene.signed_distance(cam_pts)
    tri = branching.mesh.triangles                                               # brute force over every face
    exact = [np.linalg.norm(trimesh.triangles.closest_point(tri, np.repeat(q[None], len(tri), 0)) - q, axis=1).min()
             for q in near[:40]]
    np.testing.assert_allclose(np.abs(sd[:40]), exact, rtol=0, atol=1e-12)
    field = sm.branching_sdf_mm(near * 1e3)                                      # the analytic field the mesh is of
    clear = np.abs(field) > 0.4                                                  # mm: beyond the meshing error
    assert clear.sum() > 200 and (np.sign(sd[clear]) == np.sign(field[clear])).all()
    t = scene.signed_distance(torch.tensor(cam_pts[:12].reshape(3, 4, 3), dtype=torch.float32))
    assert t.shape == (3, 4) and t.dtype == torch.float32


def test_the_zero_of_signed_distance_along_a_pixel_ray_is_the_rendered_depth():
    scene = MeshScene.from_seed(4, 1)
    frame = scene.render(32, 32)
    v, u = np.nonzero(np.isfinite(frame.depth))
    pick = np.random.default_rng(3).choice(len(v), 25, replace=False)
    uv = np.column_stack([u[pick], v[pick]]).astype(float)
    rays = frame.camera.rays(uv)
    # the first zero: march in 0.1 mm steps to the first negative sample, then bisect
    steps = np.arange(0.0, 0.2, 1e-4)
    sd = scene.signed_distance((steps[None, :, None] * rays[:, None, :]).reshape(-1, 3)).reshape(len(rays), -1)
    assert (sd[:, 0] > 0).all()
    first = np.argmax(sd < 0, axis=1)
    lo, hi = steps[first - 1], steps[first]
    for _ in range(30):
        mid = (lo + hi) / 2
        inside = scene.signed_distance(mid[:, None] * rays) > 0
        lo, hi = np.where(inside, mid, lo), np.where(inside, hi, mid)
    depth_zero = lo * rays[:, 2]
    assert np.abs(depth_zero - frame.depth[v[pick], u[pick]]).max() < 0.05e-3


def test_the_branching_centreline_branches_at_the_bifurcations_and_stays_in_the_lumen(branching):
    g = lumen_graph(branching)
    junctions = g.positions[g.degree >= 3] * 1e3
    assert len(junctions) >= 2
    for b in sm.BRANCHING_BIFURCATIONS_MM:                                      # each designed branching is found
        assert np.linalg.norm(junctions - b, axis=1).min() < 6.0, b
    path = camera_path(branching)
    positions = np.array([p for p, _ in path])
    assert len(path) == len(g.positions) > 50
    assert (sm.branching_sdf_mm(positions * 1e3) > 1.0).all()                    # all in the lumen (analytic field)
    assert positions[0, 2] > 0.09 and path[0][1][2] < -0.95                     # from the trachea's top, downwards
    forward = np.array([f for _, f in path])
    assert np.allclose(np.linalg.norm(forward, axis=1), 1.0)


def test_waypoint_files_place_the_camera(tmp_path):
    csv_file = _write(tmp_path, "w.csv", "x,y,z,dx,dy,dz\n0.0,0.0,70.0,0,0,-1\n")     # the mesh file's mm, RAS
    yaml_file = _write(tmp_path, "w.yaml", "waypoints:\n  - {position: [0.0, 0.0, 0.07], forward: [0, 0, -2]}\n")
    assert np.allclose(waypoints_from_file(yaml_file)[0][1], [0, 0, -1])
    scene = MeshScene.from_mesh(sm.BRANCHING_MESH_PATH, seed=1, frame="RAS", waypoints=csv_file)
    pose = scene.camera_to_world
    assert np.linalg.norm(pose[:3, 3] - [0, 0, 0.07]) < 0.42 * 0.008 + 1e-9
    assert pose[2, 2] < -np.cos(np.radians(22.0)) + 1e-9                        # looks down, tilted at most 22 deg
    lps = waypoints_from_file(_write(tmp_path, "l.csv", "x,y,z,dx,dy,dz\n1.0,2.0,70.0,1,0,0\n"), 1e-3,
                              np.array([-1.0, -1.0, 1.0]))          # LPS mm -> RAS m
    assert np.allclose(lps[0][0], [-0.001, -0.002, 0.07]) and np.allclose(lps[0][1], [-1, 0, 0])
    with pytest.raises(SceneError, match="malformed"):
        waypoints_from_file(_write(tmp_path, "bad.csv", "x,y\n1,2\n"))
