"""Every job on your own airway mesh: `probemde scene`, `generate`, `benchmark` and `probe` with `--mesh` on an STL,
an OBJ and a PLY of one airway, and one clear line for a bad mesh or a bad option.

The mesh scene itself (loading, rendering, signed distance, centreline) is tested in tests/core/test_mesh_scene.py."""
import json

import numpy as np
import pytest
import trimesh

from probemde_core.arm.arm_config import load_arm_configs
from probemde_core.arm.probe import STATUSES
from probemde_core.arm.workspace import reachability_mask
from probemde_core.config import split_seed_ranges
from probemde_core.sim.sample_meshes import BRANCHING_MESH_PATH
from probemde_core.sim.scene import make_scene, render_frame
from probemde_nodes.cli import main

from helpers import assert_figure

TEST_SEED = split_seed_ranges()["test"][0]


@pytest.fixture(scope="module")
def mesh_files(tmp_path_factory):
    """The shipped branching airway written as PLY, STL and OBJ (in millimetres, as a segmentation exports)."""
    d = tmp_path_factory.mktemp("meshes")
    mesh = trimesh.load(BRANCHING_MESH_PATH, force="mesh")
    mesh.apply_scale(1e3 if mesh.extents.max() < 1.0 else 1.0)        # millimetres whatever the sample holds
    paths = {}
    for ext in ("ply", "stl", "obj"):
        paths[ext] = d / f"airway.{ext}"
        mesh.export(paths[ext])
    return paths


def test_scene_renders_views_of_an_stl_an_obj_and_a_ply_alike_and_draws_the_path(mesh_files, tmp_path, capsys):
    depths = {}
    for ext, path in mesh_files.items():
        out = tmp_path / ext
        assert main(["scene", "--mesh", str(path), "--views", "3", "--resolution", "32", "--out", str(out)]) == 0
        depths[ext] = [np.load(out / f"200000_{v}" / "depth.npy") for v in range(3)]
        desc = json.loads((out / "200000_1" / "scene.json").read_text())
        assert desc["kind"] == "mesh" and desc["view"] == 1 and desc["mesh"] == str(path.resolve())
        assert len(desc["sha256"]) == 64 and (desc["units"], desc["frame"]) == ("mm", "LPS")
        assert_figure(out / "path.png", panels=(1, 3))
    for ext in ("stl", "obj"):                     # one geometry, three file formats: the same views
        for a, b in zip(depths["ply"], depths[ext]):
            assert np.isfinite(a).mean() > 0.99
            np.testing.assert_allclose(a, b, atol=1e-6)
    assert not np.allclose(depths["ply"][0], depths["ply"][1])      # the views are other places along the lumen
    assert "camera path:" in capsys.readouterr().out


def test_generate_writes_a_dataset_of_mesh_views(mesh_files, tmp_path):
    out = tmp_path / "data"
    assert main(["generate", "--mesh", str(mesh_files["obj"]), "--scenes", "1", "--views", "2", "--resolution", "16",
                 "--out", str(out)]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["arguments"]["scene_kind"] == f"mesh:{mesh_files['obj'].resolve()}?units=mm&frame=LPS"
    assert manifest["splits"]["train"] == ["train/000000.npz", "train/000001.npz"]
    frames = [np.load(out / name) for name in manifest["splits"]["train"]]
    depth = [f["depth"] for f in frames]
    assert all(d.shape == (16, 16) and np.isfinite(d).all() for d in depth) and not np.allclose(*depth)


def test_generate_refuses_a_missing_mesh_before_writing_anything(tmp_path, capsys):
    out = tmp_path / "data"
    assert main(["generate", "--mesh", str(tmp_path / "none.stl"), "--scenes", "1", "--out", str(out)]) == 2
    assert "none.stl" in capsys.readouterr().err and not out.exists()


def test_benchmark_runs_table_one_on_views_of_a_mesh(mesh_files, tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["benchmark", "--weights", "cpu", "--split", "val", "--seeds", "100000:100002", "--mesh",
                 str(mesh_files["stl"]), "--strategies", "random,probemde", "--iterations", "1",
                 "--per-iteration", "3", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["config"]["scene_kind"].startswith("mesh:") and doc["config"]["scene_kind"].endswith("frame=LPS")
    for strategy in ("random", "probemde"):
        first, last = doc["results"][strategy][0], doc["results"][strategy][-1]
        assert (first["probes"], last["probes"]) == (0, 3)
        assert 0.0 < first["mean"]["abs_rel"] < 2.0          # a prediction of mesh views, finite and not absurd
    airway = tmp_path / "airway.json"                        # the same seeds as procedural airways: other scenes
    assert main(["benchmark", "--weights", "cpu", "--split", "val", "--seeds", "100000:100002", "--strategies",
                 "random", "--iterations", "1", "--per-iteration", "3", "--json", str(airway)]) == 0
    assert json.loads(airway.read_text())["results"]["random"][0]["mean"]["abs_rel"] != \
        doc["results"]["random"][0]["mean"]["abs_rel"]


def test_probe_touches_a_mesh_within_the_arm_noise_of_its_depth(mesh_files, tmp_path):
    # the next test view: the first one's lumen narrows ahead, and the wall continued from its image's border
    # (safety.unseen_tissue 'wall') leaves the arms no reachable tissue there
    seed = TEST_SEED + 1
    spec = f"mesh:{mesh_files['ply']}?units=mm&frame=LPS"
    frame = render_frame(make_scene(seed, 0, kind=spec), 40, 40)
    v, u = np.nonzero(reachability_mask(frame.camera, frame.depth, load_arm_configs()))
    assert len(u) > 10, "the view has no reachable tissue"
    pick = np.random.default_rng(0).choice(len(u), 3, replace=False)
    out = tmp_path / "probes.json"
    assert main(["probe", "--mesh", str(mesh_files["ply"]), "--seed", str(seed),
                 "--pixels", *[f"{u[i]},{v[i]}" for i in pick], "--resolution", "40", "--json", str(out)]) == 0
    probes = json.loads(out.read_text())["probes"]
    assert all(p["status"] in STATUSES for p in probes)
    contacts = [p for p in probes if p["status"] == "contact"]
    assert contacts, probes
    for p in contacts:
        assert p["max_body_penetration_m"] <= 1e-3
        assert abs(p["error_m"]) < 2e-3                     # the arm's noise and offset, not a missed surface


@pytest.mark.parametrize("make, args, message", [
    (lambda d: d / "missing.stl", [], "missing.stl"),
    (lambda d: (d / "text.stl").write_text("solid nothing here\nbroken") and d / "text.stl", [], "text.stl"),
    (lambda d: d / "x.ply", ["--kind", "airway"], None),
])
def test_a_bad_mesh_or_option_is_one_line_and_exit_2(mesh_files, tmp_path, capsys, make, args, message):
    path = make(tmp_path)
    if message is None:                                     # --mesh with a scene spec beside it
        path, args, message = mesh_files["ply"], ["--kind", "mesh"], "either --mesh or a scene spec"
    assert main(["scene", "--mesh", str(path), *args, "--resolution", "16", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0] and "Traceback" not in err[0]


def test_a_mesh_in_metres_read_as_millimetres_is_refused_with_the_fix(mesh_files, tmp_path, capsys):
    mesh = trimesh.load(mesh_files["ply"], force="mesh")
    mesh.apply_scale(1e-3)
    path = tmp_path / "metres.ply"
    mesh.export(path)
    assert main(["scene", "--mesh", str(path), "--resolution", "16", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "units m" in err[0]
    assert main(["scene", "--mesh", str(path), "--mesh-units", "m", "--resolution", "16",
                 "--out", str(tmp_path / "o2")]) == 0
