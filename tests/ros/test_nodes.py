"""The nodes over real DDS: another stack's plain subscriber gets /probemde/depth; bad input is survived."""
import time

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from sensor_msgs.msg import CameraInfo, Image, PointCloud2

from probemde_core.camera import PinholeCamera
from probemde_nodes import conversions as cv
from probemde_nodes.node_util import EVENT_QOS, STREAM_QOS

from helpers import tiny_ensemble
from rosgraph import Graph, isolate_domain, start_node, stop

RES = 32


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    return tiny_ensemble(tmp_path_factory.mktemp("weights"), (RES, RES))


@pytest.fixture()
def graph():
    isolate_domain()
    g = Graph()
    yield g
    g.close()


def test_independent_subscriber_receives_depth_and_camera_info(graph, weights, tmp_path):
    procs = [start_node("scene_publisher", tmp_path, f"width:={RES}", f"height:={RES}", "rate_hz:=5.0"),
             start_node("mde_server", tmp_path, f"weights:={weights}")]
    try:
        got = {"depth": [], "info": []}
        node = graph.node("other_stack")           # written as another stack would: plain rclpy, default QoS depth 10
        node.create_subscription(Image, "/probemde/depth", got["depth"].append, 10)
        node.create_subscription(CameraInfo, "/probemde/camera_info", got["info"].append, 10)
        assert graph.wait_for(lambda: got["depth"] and got["info"], 90, procs), "no depth within 90 s"
        msg = got["depth"][0]
        assert msg.encoding == "32FC1" and msg.header.frame_id == "camera_optical"
        depth = cv.image_to_numpy(msg, "32FC1")
        assert depth.shape == (RES, RES) and np.isfinite(depth).all()
        assert 0.001 < depth.min() and depth.max() < 1.0, "plausible depths in metres"
        info = next(i for i in got["info"] if cv.stamp_ns(i.header.stamp) == cv.stamp_ns(msg.header.stamp))
        assert (info.width, info.height) == (RES, RES) and info.header.frame_id == "camera_optical"
    finally:
        stop(*procs)


def test_bad_messages_are_rejected_with_a_warning_and_the_server_keeps_running(graph, weights, tmp_path):
    server = start_node("mde_server", tmp_path, f"weights:={weights}")
    try:
        node = graph.node("bad_camera")
        img_pub = node.create_publisher(Image, "/camera/image_raw", STREAM_QOS)
        info_pub = node.create_publisher(CameraInfo, "/camera/camera_info", STREAM_QOS)
        meas_pub = node.create_publisher(PointCloud2, "/probemde/measurements", EVENT_QOS)
        depths = []
        node.create_subscription(Image, "/probemde/depth", depths.append, 10)
        topics = ("/camera/image_raw", "/camera/camera_info", "/probemde/measurements")
        assert graph.wait_for(lambda: all(node.count_subscribers(t) > 0 for t in topics), 60, (server,))
        cam = PinholeCamera.from_fov(RES, RES)
        rgb = np.full((RES, RES, 3), 120, np.uint8)
        stamp = [0]

        def publish(image):
            stamp[0] += 1
            hdr = cv.header(Time(sec=stamp[0]))
            info_pub.publish(cv.camera_info(cam, hdr))
            img_pub.publish(image(hdr))

        def log():
            return (tmp_path / "mde_server.log").read_text()

        def publish_bad_input():
            # the server ignores images until a camera info has arrived, and callbacks of different topics are
            # not ordered, so the bad input is sent again until every warning is in the log
            publish(lambda h: cv.numpy_to_image(np.zeros((RES, RES), np.float32), "32FC1", h))   # wrong encoding
            publish(lambda h: cv.numpy_to_image(np.zeros((RES + 4, RES, 3), np.uint8), "rgb8", h))  # wrong size
            meas_pub.publish(cv.numpy_to_cloud({"x": [np.nan], "y": [0.0], "z": [0.05]},           # NaN measurement
                                               cv.header(Time(sec=1))))

        def warned():
            text = log()
            if "encoding '32FC1'" in text and "does not match camera info" in text and "non-finite" in text:
                return True
            if time.monotonic() > next_send[0]:
                publish_bad_input()
                next_send[0] = time.monotonic() + 1.0
            return False

        next_send = [0.0]
        assert graph.wait_for(warned, 60, (server,)), log()
        publish(lambda h: cv.numpy_to_image(rgb, "rgb8", h))
        assert graph.wait_for(lambda: depths, 60, (server,)), "the server stopped answering after bad input"
        assert server.poll() is None
    finally:
        stop(server)
