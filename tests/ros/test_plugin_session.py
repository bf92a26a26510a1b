"""A session with a plug-in's planner and scene source: ``probemde --plugin MODULE session`` hands the plug-in to
its nodes (PROBEMDE_PLUGINS), so the scene publisher renders the plug-in's scene, the arm driver rebuilds it from
the description it publishes and answers the targets on it, and the planner node plans with the plug-in's
planner."""
import json
import os
import subprocess
import sys

import pytest

from lab_plugin import MODULE, write_lab_plugin
from rosgraph import isolate_domain


@pytest.fixture(autouse=True)
def domain():
    isolate_domain()


@pytest.mark.slow
def test_a_session_runs_a_plugins_planner_on_a_plugins_scene(tmp_path):
    folder = tmp_path / "plugin"
    folder.mkdir()
    write_lab_plugin(folder)
    env = {**os.environ, "PROBEMDE_NO_PROGRESS": "1",
           "PYTHONPATH": os.pathsep.join([str(folder), os.environ.get("PYTHONPATH", "")])}
    env.pop("PROBEMDE_PLUGINS", None)
    out = tmp_path / "session"
    cmd = [sys.executable, "-m", "probemde_nodes.cli", "--plugin", MODULE, "session", "--seed", "200001",
           "--scene-kind", "tilted_wall", "--strategy", "centre_first", "--iterations", "1", "--weights", "cpu",
           "--out", str(out), "--timeout", "300"]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=400)
    assert proc.returncode == 0, proc.stderr[-3000:]
    doc = json.loads((out / "session.json").read_text())
    entries = doc["results"]["centre_first"]
    assert [e["probes"] for e in entries] == [0, 5]           # the arm driver answered the plug-in planner's five
    log = (out / "logs" / "container.log").read_text()
    assert "[arm_driver]: scene seed 200001 loaded" in log and "fatal" not in log   # rebuilt from its description
