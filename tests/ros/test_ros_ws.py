"""The colcon workspace: it builds without a ROS install, `ros2 run` would find every node, one starts,
installed nodes find their config/ and urdf/ under share/ when run outside the checkout, and the launch file
starts the session's graph with its parameters, naming only executables and parameter files that exist."""
import importlib.util
import os
import subprocess
import sys
import types
from pathlib import Path

import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from std_msgs.msg import String

from rosgraph import Graph, isolate_domain, stop
from probemde_nodes.node_util import LATCHED_QOS, STATUS_READER_QOS, TOPICS

ROOT = Path(__file__).resolve().parents[2]
EXECUTABLES = ("scene_publisher", "mde_server", "probe_planner", "arm_driver", "crtk_arm_driver", "sim_crtk_arm",
               "session_recorder", "foxglove_view",
               "probemde")


def colcon_build(base: Path, *options: str) -> Path:
    """`colcon build` of ros_ws into <base>/install (build and log folders under <base> too)."""
    colcon = Path(sys.executable).with_name("colcon")
    r = subprocess.run([str(colcon), "--log-base", str(base / "log"), "build", *options,
                        "--build-base", str(base / "build"), "--install-base", str(base / "install")],
                       cwd=ROOT / "ros_ws", capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return base / "install"


@pytest.fixture(scope="module")
def install(tmp_path_factory):
    return colcon_build(tmp_path_factory.mktemp("colcon"), "--symlink-install")


@pytest.fixture(scope="module")
def copied_install(tmp_path_factory):
    """A plain (copying) install, as a lab deploys it: nothing in it points back into the checkout."""
    return colcon_build(tmp_path_factory.mktemp("colcon_copy"))


def sourced(install: Path, command: str) -> list[str]:
    """bash running ``command`` in the sourced workspace, with no PROBEMDE_CONFIG_DIR to lean on."""
    return ["bash", "-c", f"unset PROBEMDE_CONFIG_DIR; source '{install}/setup.bash' && {command}"]


def prefix_of(install: Path, package: str) -> Path:
    """What ament_index_python.get_package_prefix does for `ros2 run`, over the workspace's AMENT_PREFIX_PATH."""
    from ament_index_python.packages import get_package_prefix

    old = os.environ.get("AMENT_PREFIX_PATH")
    os.environ["AMENT_PREFIX_PATH"] = os.pathsep.join([str(install / package)] + ([old] if old else []))
    try:
        return Path(get_package_prefix(package))
    finally:
        if old is None:
            del os.environ["AMENT_PREFIX_PATH"]
        else:
            os.environ["AMENT_PREFIX_PATH"] = old


def test_both_packages_build_as_ament_python(install):
    for pkg in ("probemde_core", "probemde_nodes"):
        assert (install / pkg / "share" / "ament_index" / "resource_index" / "packages" / pkg).is_file()
        assert (install / pkg / "share" / pkg / "package.xml").is_file()


def test_ros2_run_resolves_every_executable(install):
    prefix = prefix_of(install, "probemde_nodes")
    for exe in EXECUTABLES:
        path = prefix / "lib" / "probemde_nodes" / exe
        assert path.is_file() and os.access(path, os.X_OK), f"ros2 run probemde_nodes {exe} would fail"


def test_an_installed_executable_starts_and_publishes(install, tmp_path):
    isolate_domain()
    exe = prefix_of(install, "probemde_nodes") / "lib" / "probemde_nodes" / "scene_publisher"
    # as a ROS user runs it: source the workspace, then the executable `ros2 run` resolved
    cmd = f"source '{install}/setup.bash' && exec '{exe}' --ros-args -p width:=16 -p height:=16 -p seed:=200004"
    proc = subprocess.Popen(["bash", "-c", cmd], stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    g = Graph()
    try:
        got = []
        g.node("listener").create_subscription(String, "/sim/scene_description", got.append, LATCHED_QOS)
        assert g.wait_for(lambda: got, 60, (proc,)), "the installed scene_publisher published nothing"
        assert '"seed":200004' in got[0].data
    finally:
        g.close()
        stop(proc)


def test_installed_packages_find_config_and_urdf_under_share(copied_install, tmp_path):
    share = copied_install / "probemde_core" / "share" / "probemde_core"
    for name in ("dataset.yaml", "arm.yaml", "arm_left.yaml", "profiles/cpu.yaml", "mde_server.yaml"):
        assert (share / "config" / name).read_text() == (ROOT / "config" / name).read_text()
    for name in ("virtuoso_arm.urdf", "virtuoso_arm_left.urdf"):
        assert (share / "urdf" / name).read_text() == (ROOT / "urdf" / name).read_text()
    probe = (f"'{sys.executable}' -c 'from probemde_core.config import config_dir; "
             "from probemde_core.arm.arm_config import "
             "load_arm_config; from probemde_core.arm.urdf import urdf_path; "
             "print(config_dir()); print(urdf_path(load_arm_config(\"arm_left.yaml\")))'")
    r = subprocess.run(sourced(copied_install, probe), cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-3000:]
    assert r.stdout.split() == [str(share / "config"), str(share / "urdf" / "virtuoso_arm_left.urdf")]


def test_an_installed_node_runs_outside_the_checkout(copied_install, tmp_path):
    """The arm driver reads both arms' configs and URDFs at start: run from the copy, it comes up and reports."""
    isolate_domain()
    exe = prefix_of(copied_install, "probemde_nodes") / "lib" / "probemde_nodes" / "arm_driver"
    log = open(tmp_path / "arm_driver.log", "w")
    proc = subprocess.Popen(sourced(copied_install, f"exec '{exe}'"), cwd=tmp_path, stdout=log,
                            stderr=subprocess.STDOUT, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    g = Graph()
    try:
        got = []
        g.node("monitor").create_subscription(DiagnosticArray, TOPICS["status"], got.append, STATUS_READER_QOS)
        assert g.wait_for(lambda: any(st.name.endswith("arm_driver") for m in got for st in m.status), 120, (proc,)), \
            (tmp_path / "arm_driver.log").read_text()[-3000:]
    finally:
        g.close()
        stop(proc)
    text = (tmp_path / "arm_driver.log").read_text()
    assert "arms: right (config/arm.yaml), left (config/arm_left.yaml)" in text, text[-2000:]
    assert "Traceback" not in text and "fatal" not in text, text[-2000:]


class _Recorded:
    """A stand-in for a launch action or substitution: it keeps what it was built with."""

    def __init__(self, *args, **kw) -> None:
        self.args, self.kw = args, kw


def _stub_launch(monkeypatch) -> None:
    """`launch` and `launch_ros` as modules of _Recorded classes, where the real ones are not installed."""
    if importlib.util.find_spec("launch") is not None and importlib.util.find_spec("launch_ros") is not None:
        return
    for module, names in (("launch", ("LaunchDescription",)), ("launch.actions", ("DeclareLaunchArgument",)),
                          ("launch.substitutions", ("LaunchConfiguration",)), ("launch_ros", ()),
                          ("launch_ros.actions", ("Node",))):
        stub = types.ModuleType(module)
        for name in names:
            setattr(stub, name, type(name, (_Recorded,), {}))
        monkeypatch.setitem(sys.modules, module, stub)


def test_the_launch_file_starts_the_sessions_graph_with_its_defaults(monkeypatch, capsys):
    """The installed launch file is `probemde session`'s graph: its nodes, executables and config files exist, and
    with its arguments' defaults each node gets the parameters a plain `probemde session` gives it (but the
    bag's path, and the session's monitor among the server's first readers: there is none under ros2 launch)."""
    from probemde_nodes import session_runner
    from probemde_nodes.cli import main as cli_main
    from probemde_nodes.session_runner import SESSION_MONITOR, node_params

    _stub_launch(monkeypatch)
    launch = ROOT / "src" / "probemde_nodes" / "launch" / "probemde_session.launch.py"
    spec = importlib.util.spec_from_file_location("probemde_session_launch", launch)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    entities = module.generate_launch_description().args[0]
    defaults = {a.args[0]: a.kw["default_value"] for a in entities if type(a).__name__ == "DeclareLaunchArgument"}
    setup = (ROOT / "src" / "probemde_nodes" / "setup.py").read_text()
    launched = {}
    for node in (e for e in entities if type(e).__name__ == "Node"):
        exe = node.kw["executable"]
        assert f'"{exe} = probemde_nodes.nodes.{exe}:main"' in setup, f"{exe} is no console script"
        *files, extra = node.kw["parameters"]
        assert files == [str(ROOT / "config" / f"{exe}.yaml")], files
        # launch_ros reads a substitution's text as YAML
        launched[exe] = {k: yaml.safe_load(defaults[v.args[0]]) if isinstance(v, _Recorded) else v
                         for k, v in extra.items()}

    class Started(Exception):
        pass

    def run_session(opts, on_snapshot, log=print):
        raise Started(opts)

    monkeypatch.setattr(session_runner, "run_session", run_session)
    with pytest.raises(Started) as started:
        cli_main(["session"])
    capsys.readouterr()
    session = node_params(started.value.args[0])
    readers = session["mde_server"]["first_readers"].split(",")
    session["mde_server"]["first_readers"] = ",".join(n for n in readers if n != SESSION_MONITOR)
    session["session_recorder"]["bag"] = module.BAG
    assert launched == {name: session[name] for name in launched}
    assert set(launched) == {"session_recorder", "scene_publisher", "mde_server", "probe_planner", "arm_driver"}
    assert launched["probe_planner"]["scene_seed"] == launched["scene_publisher"]["seed"] == 200000
