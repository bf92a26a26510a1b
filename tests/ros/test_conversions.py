"""Message <-> numpy conversion: round trips and the rejection of malformed messages."""
import numpy as np
import pytest
from builtin_interfaces.msg import Time
from sensor_msgs.msg import PointField

from probemde_core.camera import PinholeCamera
from probemde_nodes import conversions as cv

HDR = cv.header(Time(sec=12, nanosec=345))


def test_rgb8_and_32fc1_round_trip():
    rgb = np.random.default_rng(0).integers(0, 255, (5, 7, 3), dtype=np.uint8)
    msg = cv.numpy_to_image(rgb, "rgb8", HDR)
    assert (msg.height, msg.width, msg.step, msg.encoding) == (5, 7, 21, "rgb8")
    assert msg.header.frame_id == "camera_optical"
    assert np.array_equal(cv.image_to_numpy(msg, "rgb8"), rgb)
    depth = np.linspace(0.01, 0.1, 35, dtype=np.float32).reshape(5, 7)
    msg = cv.numpy_to_image(depth, "32FC1", HDR)
    assert msg.step == 28
    assert np.array_equal(cv.image_to_numpy(msg, "32FC1"), depth)
    assert cv.stamp_ns(msg.header.stamp) == 12_000_000_345


def test_bgr8_is_converted_and_padded_rows_are_read():
    bgr = np.zeros((2, 3, 3), np.uint8)
    bgr[..., 0] = 200                                   # blue
    msg = cv.numpy_to_image(bgr, "bgr8", HDR)
    msg.step = 12                                        # pad each 9-byte row to 12 bytes
    msg.data = b"".join(bgr[r].tobytes() + b"\0\0\0" for r in range(2))
    rgb = cv.image_to_numpy(msg, ("rgb8", "bgr8"))
    assert rgb.shape == (2, 3, 3) and (rgb[..., 2] == 200).all() and (rgb[..., 0] == 0).all()


@pytest.mark.parametrize("mutate, match", [
    (lambda m: setattr(m, "encoding", "mono16"), "encoding"),
    (lambda m: setattr(m, "height", 9), "bytes"),
    (lambda m: setattr(m, "data", b"\0" * 3), "bytes"),
])
def test_malformed_images_are_rejected(mutate, match):
    msg = cv.numpy_to_image(np.zeros((4, 4), np.float32), "32FC1", HDR)
    mutate(msg)
    with pytest.raises(ValueError, match=match):
        cv.image_to_numpy(msg, "32FC1")


def test_camera_info_round_trip():
    cam = PinholeCamera.from_fov(64, 48, 85.0)
    info = cv.camera_info(cam, HDR)
    assert list(info.k)[2] == cam.cx and info.distortion_model == "plumb_bob"
    assert cv.camera_from_info(info) == cam
    info.k = [0.0] * 9
    with pytest.raises(ValueError, match="camera fx = 0.0 is not a finite number"):
        cv.camera_from_info(info)
    good = list(cv.camera_info(cam, HDR).k)
    # non-finite (issue 13), implausible focal lengths and principal points (issue 36): each names its field
    for i, bad, name in ((0, float("nan"), "fx"), (4, float("inf"), "fy"), (2, float("nan"), "cx"), (0, 1e-300, "fx"),
                         (4, -50.0, "fy"), (0, 1e9, "fx"), (5, -1e6, "cy")):
        k = list(good)
        k[i] = bad
        info.k = k
        with pytest.raises(ValueError, match=f"camera info: camera {name} = "):
            cv.camera_from_info(info)
    info.k, info.width = good, 10**6
    with pytest.raises(ValueError, match="camera width = 1000000 is not an integer from 1 to 16384"):
        cv.camera_from_info(info)


def test_point_cloud_round_trip_any_field_order():
    cols = {"u": np.arange(4.0), "v": np.arange(4.0) * 2, "x": np.ones(4), "y": np.zeros(4), "z": np.full(4, 0.5)}
    msg = cv.numpy_to_cloud(cols, HDR)
    assert msg.width == 4 and msg.point_step == 20
    back = cv.cloud_to_numpy(msg, ("z", "u"))
    assert np.array_equal(back["z"], np.full(4, 0.5, np.float32)) and np.array_equal(back["u"], np.arange(4.0))
    empty = cv.cloud_to_numpy(cv.numpy_to_cloud({"x": np.zeros(0)}, HDR), ("x",))
    assert empty["x"].shape == (0,)


def test_malformed_clouds_are_rejected():
    msg = cv.numpy_to_cloud({"x": np.ones(3)}, HDR)
    with pytest.raises(ValueError, match="lacks field"):
        cv.cloud_to_numpy(msg, ("x", "y"))
    msg.fields[0].datatype = PointField.FLOAT64
    with pytest.raises(ValueError, match="FLOAT32"):
        cv.cloud_to_numpy(msg, ("x",))
    msg = cv.numpy_to_cloud({"x": np.ones(3)}, HDR)
    msg.width = 5
    with pytest.raises(ValueError, match="bytes"):
        cv.cloud_to_numpy(msg, ("x",))


def test_status_round_trip():
    msg = cv.status_array(Time(sec=1), "probe_planner", "probing", {"iteration": 2, "u_total": "1e-6"})
    assert cv.status_values(msg) == [("probemde/probe_planner", "probing", {"iteration": "2", "u_total": "1e-6"})]


def test_node_parameters_reach_the_command_line_as_typed_yaml():
    from probemde_nodes.processes import node_command, param_text

    # a bag path like '123' or 'true' must stay a string (issue 13), quotes inside doubled as YAML wants
    assert param_text("123") == "'123'" and param_text("it's") == "'it''s'"
    assert param_text(["arm.yaml", "arm_left.yaml"]) == "['arm.yaml', 'arm_left.yaml']"
    assert param_text(True) == "true" and param_text(3) == "3" and param_text(1e-8) == "1e-08"
    cmd = node_command("session_recorder", {"bag": "123"})
    assert cmd[-2:] == ["-p", "session_recorder:bag:='123'"]


def test_container_parameters_reach_each_node_typed_as_rcl_parses_them(tmp_path):
    """The composed nodes' overrides go through one params file with a section per node: rcl itself parses it
    (no aliases for a list two nodes share), each node gets its own values, strings stay strings."""
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node

    from probemde_nodes.processes import container_command

    arms = ["arm.yaml", "arm_left.yaml"]
    params = {"probe_planner": {"strategy": "lookahead", "retries": 2, "min_gain": 1e-8, "arm_configs": arms},
              "arm_driver": {"seed": 200001, "arm_configs": arms},
              "mde_server": {"weights": "123", "first_readers": "session_recorder,probe_planner"}}
    cmd = container_command(["probe_planner", "arm_driver", "mde_server"], params, tmp_path)
    assert cmd[3:6] == ["probe_planner", "arm_driver", "mde_server"] and cmd[6] == "--ros-args"
    context = Context()
    rclpy.init(args=["container", *cmd[6:]], context=context)
    try:
        seen = {}
        for name in params:
            node = Node(name, context=context, automatically_declare_parameters_from_overrides=True)
            seen[name] = {k: node.get_parameter(k).value for k in params[name]}
            node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
    assert seen["probe_planner"] == params["probe_planner"]
    assert seen["arm_driver"] == params["arm_driver"]
    assert seen["mde_server"]["weights"] == "123"                     # a string, not the integer 123
    assert seen["mde_server"]["first_readers"] == "session_recorder,probe_planner"


def test_a_users_ros_args_reach_every_node_after_the_packages_config(tmp_path):
    """`probemde session ... --ros-args --params-file FILE -p NODE:NAME:=VALUE`: the user's file comes after the
    package's config/<node>.yaml and the session's own values, so it overrides both, alone or composed (rcl itself
    parses the command lines here); a -p beats any file."""
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node

    from probemde_core.config import config_dir
    from probemde_nodes.processes import container_command, node_command

    user = tmp_path / "lab.yaml"
    user.write_text("mde_server:\n  ros__parameters:\n    weights: lab_ensemble\n    device: cuda:0\n")
    ros_args = ["--params-file", str(user), "-p", "mde_server:output_resolution:=camera"]
    params = {"mde_server": {"weights": "standard_noise", "output_resolution": "model"},
              "probe_planner": {"weights": "standard_noise"}}
    alone = node_command("mde_server", params["mde_server"], ros_args)
    composed = container_command(["probe_planner", "mde_server"], params, tmp_path, ros_args)
    package = str(config_dir() / "mde_server.yaml")
    assert alone.index(package) < alone.index("mde_server:weights:='standard_noise'") < alone.index(str(user))
    assert composed.index(package) < composed.index(str(tmp_path / "container_params.yaml")) < \
        composed.index(str(user))
    for cmd, names in ((alone, ["mde_server"]), (composed, ["probe_planner", "mde_server"])):
        context = Context()
        rclpy.init(args=["node", *cmd[cmd.index("--ros-args"):]], context=context)
        try:
            seen = {}
            for name in names:
                node = Node(name, context=context, automatically_declare_parameters_from_overrides=True)
                seen[name] = {k: node.get_parameter(k).value for k in ("weights", "device", "output_resolution")
                              if node.has_parameter(k)}
                node.destroy_node()
        finally:
            rclpy.shutdown(context=context)
        assert seen["mde_server"] == {"weights": "lab_ensemble", "device": "cuda:0", "output_resolution": "camera"}
        if "probe_planner" in seen:
            assert seen["probe_planner"]["weights"] == "standard_noise"


@pytest.mark.parametrize("text, args, needle", [
    ("foo:\n  ros__parameters: {a: 1}\n", [], "section 'foo' is not a node of the session"),
    ("mde_server: {weights: x}\n", [], "must hold 'ros__parameters:'"),
    ("mde_server: [\n", [], "is not valid YAML"),
    (None, ["-p", "weights"], "is not NAME:=VALUE"),
    (None, ["--params-file"], "needs a value"),
])
def test_bad_ros_args_of_a_session_are_one_line_errors_before_anything_starts(tmp_path, text, args, needle):
    from probemde_core.errors import ProbeMDEError
    from probemde_nodes.ros_args import check_ros_args, split_ros_args

    assert split_ros_args(["session", "--seed", "1", "--ros-args", "-p", "a:=1", "--", "--iterations", "0"]) == \
        (["session", "--seed", "1", "--iterations", "0"], ["-p", "a:=1"])
    if text is not None:
        (tmp_path / "p.yaml").write_text(text)
        args = ["--params-file", str(tmp_path / "p.yaml")]
    with pytest.raises(ProbeMDEError, match=needle) as exc:
        check_ros_args(args)
    assert "\n" not in str(exc.value)
