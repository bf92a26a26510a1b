"""The scene publisher's moving camera over real DDS: with camera_speed_m_s > 0 every tick is a new frame (its own
stamp, image and ground-truth depth, camera info of the same stamp); with the default 0 the one static frame is
republished."""
import numpy as np
import pytest
from sensor_msgs.msg import CameraInfo, Image

from probemde_nodes import conversions as cv
from probemde_nodes.node_util import STREAM_QOS
from rosgraph import start_node, stop

RES = 32


def _watch(graph, name: str) -> dict:
    got = {"image": [], "depth": [], "info": []}
    node = graph.node(name)
    node.create_subscription(Image, "/camera/image_raw", got["image"].append, STREAM_QOS)
    node.create_subscription(Image, "/sim/depth_ground_truth", got["depth"].append, STREAM_QOS)
    node.create_subscription(CameraInfo, "/camera/camera_info", got["info"].append, STREAM_QOS)
    return got


def _by_stamp(msgs: list) -> dict:
    return {cv.stamp_ns(m.header.stamp): m for m in msgs}


@pytest.mark.parametrize("renderer", ["mesh", "trace"])
def test_a_moving_camera_publishes_a_new_frame_every_tick(graph, tmp_path, renderer):
    # 0.2 mm a tick: the camera reaches the end of the default scene's 22.5 mm path after ~11 s, so no two frames
    # of the test lie at the same place on the way out and back (where 'trace' frames are the same image)
    proc = start_node("scene_publisher", tmp_path, f"width:={RES}", f"height:={RES}", "rate_hz:=10.0",
                      "camera_speed_m_s:=0.002", f"camera_renderer:={renderer}")
    try:
        got = _watch(graph, "moving_camera_watcher")

        def frames() -> list:
            """(image, depth) pairs of one stamp, camera info of that stamp received too."""
            images, depths, infos = (_by_stamp(got[k]) for k in ("image", "depth", "info"))
            return [(images[s], depths[s]) for s in sorted(images) if s in depths and s in infos]

        assert graph.wait_for(lambda: len(frames()) >= 4, 60, (proc,)), \
            f"fewer than 4 stamped frames in 60 s: {[len(v) for v in got.values()]}"
        pairs = frames()
        rgb = [cv.image_to_numpy(i, "rgb8") for i, _ in pairs]
        depth = [cv.image_to_numpy(d, "32FC1") for _, d in pairs]
        assert all(d.shape == (RES, RES) and np.isfinite(d).mean() > 0.99 for d in depth)
        assert all(not np.array_equal(a, b) for a, b in zip(rgb, rgb[1:])), "every frame a new image"
        assert all(not np.array_equal(a, b) for a, b in zip(depth, depth[1:])), "every frame a new pose"
    finally:
        stop(proc)


def test_the_default_static_camera_republishes_one_frame(graph, tmp_path):
    proc = start_node("scene_publisher", tmp_path, f"width:={RES}", f"height:={RES}", "rate_hz:=10.0")
    try:
        got = _watch(graph, "static_camera_watcher")
        assert graph.wait_for(lambda: len(got["image"]) >= 3 and len(got["depth"]) >= 3, 60, (proc,))
        assert len({bytes(m.data) for m in got["image"]}) == 1 and len({bytes(m.data) for m in got["depth"]}) == 1
        assert len({cv.stamp_ns(m.header.stamp) for m in got["image"]}) == len(got["image"])
    finally:
        stop(proc)
