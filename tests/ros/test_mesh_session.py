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
    done = _probemde("session", "--mesh", str(mesh), "--mesh-frame", "RAS", "--seed", "200001", "--view", "2",
                     "--iterations", "1",
                     "--weights", "cpu", "--out", str(out), "--timeout", "300", timeout=400)
    assert done.returncode == 0, done.stderr[-3000:]
    session = json.loads((out / "session.json").read_text())
    assert session["config"]["view"] == 2
    results = session["results"]["probemde"]
    assert [e["probes"] for e in results] == [0, 5]
    (msg,) = list(read_bag(out / "bag", ["/sim/scene_description"]))
    scene = json.loads(decode_cdr(msg.type_name, msg.data).data)
    assert scene["kind"] == "mesh" and scene["mesh"] == str(mesh.resolve())
    assert scene["sha256"] == hashlib.sha256(mesh.read_bytes()).hexdigest()
    assert (scene["seed"], scene["view"], scene["frame"]) == (200001, 2, "RAS")
    evaluated = _probemde("eval", str(out / "bag"), "--json", str(tmp_path / "eval.json"), timeout=300)
    assert evaluated.returncode == 0, evaluated.stderr[-3000:]
    rows = json.loads((tmp_path / "eval.json").read_text())["results"]["probemde"]
    assert [r["probes"] for r in rows] == [0, 5]
    for session_row, bag_row in zip(results, rows):
        assert bag_row["mean"]["abs_rel"] == pytest.approx(session_row["mean"]["abs_rel"], rel=1e-6)
        assert bag_row["mean"]["rmse"] == pytest.approx(session_row["mean"]["rmse"], rel=1e-6)


def test_the_scene_publisher_moves_the_camera_along_a_mesh_on_next_view(graph, tmp_path):
    from std_msgs.msg import String
    from std_srvs.srv import Trigger

    from probemde_nodes.node_util import LATCHED_QOS
    from rosgraph import start_node, stop

    proc = start_node("scene_publisher", tmp_path, "scene_kind:=mesh", "width:=32", "height:=32", "rate_hz:=5.0")
    try:
        node = graph.node("view_watcher")
        scenes = []
        node.create_subscription(String, "/sim/scene_description", lambda m: scenes.append(json.loads(m.data)),
                                 LATCHED_QOS)
        assert graph.wait_for(lambda: scenes, 60, (proc,)), "no scene description in 60 s"
        assert (scenes[0]["kind"], scenes[0]["view"]) == ("mesh", 0)
        client = node.create_client(Trigger, "/scene_publisher/next_view")
        assert graph.wait_for(client.service_is_ready, 30, (proc,))
        future = client.call_async(Trigger.Request())
        assert graph.wait_for(future.done, 60, (proc,)) and future.result().success
        assert graph.wait_for(lambda: any(s["view"] == 1 for s in scenes), 30, (proc,))
        moved = next(s for s in scenes if s["view"] == 1)
        assert moved["seed"] == scenes[0]["seed"] and moved["sha256"] == scenes[0]["sha256"]
        assert moved["camera_pose"] != scenes[0]["camera_pose"]          # another place along the lumen
    finally:
        stop(proc)
