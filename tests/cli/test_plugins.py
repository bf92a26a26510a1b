"""The three doors: a planner, a touch sensor and a scene source, each one small module of a user's own, run by the
benchmark and ``probemde scene`` through ``--plugin`` with no file of the project changed."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from probemde_core.camera import DEFAULT_FOV_DEG

from lab_plugin import write_lab_plugin

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def plugin_env(tmp_path_factory):
    folder = write_lab_plugin(tmp_path_factory.mktemp("lab_plugin"))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(folder), os.environ.get("PYTHONPATH", "")])}
    env.pop("PROBEMDE_PLUGINS", None)
    return env


def _probemde(env, *args, cwd=ROOT):
    return subprocess.run([sys.executable, "-m", "probemde_nodes.cli", "--plugin", "my_lab_doors", *args],
                          cwd=cwd, env=env, capture_output=True, text=True, timeout=600)


def test_the_benchmark_runs_a_planner_a_sensor_and_a_scene_of_a_plugin(plugin_env, tmp_path):
    out = tmp_path / "bench.json"
    r = _probemde(plugin_env, "benchmark", "--weights", "cpu", "--split", "val", "--seeds", "100000:100002",
                  "--strategies", "random,centre_first", "--iterations", "2", "--per-iteration", "3",
                  "--probe", "biased_gt", "--scene-kind", "tilted_wall", "--json", str(out))
    assert r.returncode == 0, r.stderr[-2000:]
    assert "Centre First" in r.stdout                         # the planner's own label in the report
    doc = json.loads(out.read_text())
    assert doc["config"]["strategies"] == ["random", "centre_first"]   # plug-ins after the built-ins
    assert doc["config"]["touch"] == "biased_touch" and doc["config"]["probe"] == "biased_gt"
    assert doc["config"]["scene_kind"] == "tilted_wall"
    assert set(doc["results"]) == {"random", "centre_first"}
    assert [e["probes"] for e in doc["results"]["centre_first"]] == [0, 3, 6]


def test_probemde_scene_renders_a_plugin_scene_and_its_description_names_its_kind(plugin_env, tmp_path):
    r = _probemde(plugin_env, "scene", "--kind", "tilted_wall", "--seed", "200003", "--resolution", "32",
                  "--out", str(tmp_path / "s"))
    assert r.returncode == 0, r.stderr[-2000:]
    desc = json.loads((tmp_path / "s" / "200003_0" / "scene.json").read_text())
    assert desc == {"kind": "tilted_wall", "seed": 200003, "view": 0, "fov_deg": DEFAULT_FOV_DEG}
    depth = np.load(tmp_path / "s" / "200003_0" / "depth.npy")
    centre = depth[16, 16]
    assert depth.shape == (32, 32) and 0.025 < centre < 0.026     # 0.02 + 0.002 * 3 at the axis; half a row below
    assert (np.diff(depth[:, 16]) < 0).all()             # the wall tilts towards the camera down the image
    again = _probemde(plugin_env, "scene", "--from-json", str(tmp_path / "s" / "200003_0" / "scene.json"),
                      "--resolution", "32", "--out", str(tmp_path / "t"))
    assert again.returncode == 0, again.stderr[-2000:]
    assert np.array_equal(np.load(tmp_path / "t" / "200003_0" / "depth.npy"), depth)


def test_a_missing_or_broken_plugin_is_one_line(plugin_env, tmp_path):
    r = _probemde(plugin_env, "--plugin", "no_such_lab_module", "scene", "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "plug-in 'no_such_lab_module' not found" in r.stderr
    assert "Traceback" not in r.stderr
    (tmp_path / "broken_lab.py").write_text("raise RuntimeError('half-written')\n")
    env = {**plugin_env, "PYTHONPATH": os.pathsep.join([str(tmp_path), plugin_env["PYTHONPATH"]])}
    r = _probemde(env, "--plugin", "broken_lab", "scene", "--out", str(tmp_path / "y"))
    assert r.returncode == 2 and "plug-in 'broken_lab' failed to load: RuntimeError: half-written" in r.stderr


def test_probemde_generate_renders_a_dataset_of_a_plugin_scene(plugin_env, tmp_path):
    from probemde_core.data import dataset as ds

    r = _probemde(plugin_env, "generate", "--out", str(tmp_path / "d"), "--scenes", "3", "--views", "1",
                  "--kind", "tilted_wall", "--resolution", "32")
    assert r.returncode == 0, r.stderr[-2000:]
    manifest = ds.read_manifest(tmp_path / "d")
    assert manifest["arguments"]["scene_kind"] == "tilted_wall"
    train = ds.load_split(tmp_path / "d", "train")
    seed = manifest["scene_seeds"]["train"][0]
    wall_m = 0.02 + 0.002 * (seed % 5)                     # the plug-in's wall depth on the optical axis
    assert abs(float(train.depth[0][16, 16]) - wall_m) < 0.001
    assert (np.diff(train.depth[0][:, 16]) < 0).all()      # tilted towards the camera down the image


def test_a_plugins_code_is_part_of_a_runs_provenance(plugin_env, tmp_path):
    """A run of a plug-in's planner records the plug-in's source in its code hash: an edited plug-in is other code."""
    code = ("import json\nfrom probemde_core.evaluation.provenance import code_hash\nprint(json.dumps(code_hash()))")
    hashes = []
    for plugins in ("", "my_lab_doors", "my_lab_doors"):
        env = {**plugin_env, "PROBEMDE_PLUGINS": plugins}
        done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
        assert done.returncode == 0, done.stderr
        hashes.append(json.loads(done.stdout))
        folder = Path(plugin_env["PYTHONPATH"].split(os.pathsep)[0])
        if len(hashes) == 2:                                  # the lab edits its planner
            path = folder / "my_lab_doors.py"
            path.write_text(path.read_text() + "\n# tuned\n")
    assert len(set(hashes)) == 3, "the plug-in's source (and its edit) must change the code hash"

