"""A session on your own airway mesh: ``probemde session --mesh FILE`` streams a view of the mesh, the arm driver
rebuilds it from the description and touches it, the bag records which mesh (by content hash) and which view, and
``probemde eval`` turns the bag alone into the session's metrics."""
import hashlib
import json
import os
import shutil
import subprocess
import sys

import pytest

from probemde_core.sim.sample_meshes import BRANCHING_MESH_PATH
from probemde_core.wire.bag.cdr import decode_cdr
from probemde_core.wire.bag.reader import read_bag
from rosgraph import isolate_domain


@pytest.fixture(autouse=True)
def domain():
    isolate_domain()


def _probemde(*args: str, timeout: float) -> subprocess.CompletedProcess:
    env = {**os.environ, "PROBEMDE_NO_PROGRESS": "1"}
    return subprocess.run([sys.executable, "-m", "probemde_nodes.cli", *args], env=env, capture_output=True,
                          text=True, timeout=timeout)


@pytest.mark.slow
def test_a_session_on_a_mesh_records_the_mesh_and_eval_recomputes_its_metrics(tmp_path):
    mesh = tmp_path / "patient_airway.ply"
    shutil.copy(BRANCHING_MESH_PATH, mesh)
    out = tmp_path / "session"
    done = _probemde("session", "--mesh", str(mesh), "--mesh-frame", "RAS", "--seed", "200001", "--iterations", "1",
                     "--weights", "cpu", "--out", str(out), "--timeout", "300", timeout=400)
    assert done.returncode == 0, done.stderr[-3000:]
    results = json.loads((out / "session.json").read_text())["results"]["probemde"]
    assert [e["probes"] for e in results] == [0, 5]
    (msg,) = list(read_bag(out / "bag", ["/sim/scene_description"]))
    scene = json.loads(decode_cdr(msg.type_name, msg.data).data)
    assert scene["kind"] == "mesh" and scene["mesh"] == str(mesh.resolve())
    assert scene["sha256"] == hashlib.sha256(mesh.read_bytes()).hexdigest()
    assert (scene["seed"], scene["view"], scene["frame"]) == (200001, 0, "RAS")
    evaluated = _probemde("eval", str(out / "bag"), "--json", str(tmp_path / "eval.json"), timeout=300)
    assert evaluated.returncode == 0, evaluated.stderr[-3000:]
    rows = json.loads((tmp_path / "eval.json").read_text())["results"]["probemde"]
    assert [r["probes"] for r in rows] == [0, 5]
    for session_row, bag_row in zip(results, rows):
        assert bag_row["mean"]["abs_rel"] == pytest.approx(session_row["mean"]["abs_rel"], rel=1e-6)
        assert bag_row["mean"]["rmse"] == pytest.approx(session_row["mean"]["rmse"], rel=1e-6)
