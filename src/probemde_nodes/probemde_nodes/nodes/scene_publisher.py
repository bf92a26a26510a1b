"""Simulated endoscope camera: streams a rendered airway scene's image, camera info and ground truth.

Publishes the scene description latched so the arm driver builds the same world; the
``~/next_scene`` Trigger service moves to the next scene seed, ``~/next_view`` to the next view of the same one.
With ``compressed_format`` it also publishes each frame as a CompressedImage (image_transport's compressed topic),
so a session runs on compressed images as it would on a real camera's. With ``camera_speed_m_s`` > 0 the camera
moves along the scene's lumen (sim.camera_stream.MovingCamera): a new frame every tick, rendered ahead, stamped
with the time of its pose; the latched scene description stays the path's start view.
"""
from __future__ import annotations

from rclpy.node import Node
from rclpy.time import Time
from std_msgs.msg import String
from std_srvs.srv import Trigger
from sensor_msgs.msg import CameraInfo, CompressedImage, Image
from diagnostic_msgs.msg import DiagnosticArray

from probemde_core.sim.camera_stream import CAMERA_RENDERERS, MAX_CAMERA_SPEED_M_S, MovingCamera, RenderAhead
from probemde_core.sim.scene import render_frame
from probemde_core.wire.contract import SCENE_PUBLISHER, TOPICS, ScenePublisherStatus
from probemde_core.camera import DEFAULT_FOV_DEG
from probemde_core.sim.scene import DEFAULT_SCENE_KIND, make_scene, scene_to_json

from ..conversions import camera_info, header, numpy_to_compressed, numpy_to_image, status_message
from ..node_util import OK, Diagnostics, declare, run_node, topic_qos


class ScenePublisher(Node):
    def __init__(self) -> None:
        super().__init__(SCENE_PUBLISHER)
        self.seed = declare(self, "seed", 200000, "scene seed of the simulated airway", (0, 2**31 - 1))
        self.view = declare(self, "view", 0, "camera view index within the scene", (0, 10000))
        self.scene_kind = declare(self, "scene_kind", DEFAULT_SCENE_KIND,
                                  "scene source the seed is drawn from (a plug-in's kind, or the procedural airway)")
        self.width = declare(self, "width", 128, "image width [px]", (8, 4096))
        self.height = declare(self, "height", 128, "image height [px]", (8, 4096))
        self.fov_deg = declare(self, "fov_deg", DEFAULT_FOV_DEG, "horizontal field of view [deg]", (20.0, 140.0))
        rate = declare(self, "rate_hz", 4.0, "frame rate of the camera stream [Hz]", (0.1, 60.0))
        self.period_s = 1.0 / rate
        self.camera_speed = declare(self, "camera_speed_m_s", 0.0, "speed of the camera along the scene's lumen, "
                                    "out and back [m/s] (0: a static camera, its one frame republished)",
                                    (0.0, MAX_CAMERA_SPEED_M_S))
        self.camera_renderer = declare(self, "camera_renderer", CAMERA_RENDERERS[0], "how a moving camera's frames "
                                       "are rendered: 'mesh' (the scene's surface ray-cast) or 'trace' (the scene's "
                                       "own renderer)")
        if self.camera_renderer not in CAMERA_RENDERERS:
            raise ValueError(f"camera_renderer '{self.camera_renderer}' is not one of {', '.join(CAMERA_RENDERERS)}")
        self.ahead: RenderAhead | None = None
        self.compressed_format = declare(self, "compressed_format", "", "also publish each frame compressed on "
                                         f"{TOPICS['image_compressed']}: 'png' or 'jpeg' ('' = raw images only)")
        if self.compressed_format not in ("", "png", "jpeg"):
            raise ValueError(f"compressed_format '{self.compressed_format}' is not '', 'png' or 'jpeg'")
        self.jpeg_quality = declare(self, "jpeg_quality", 90, "JPEG quality of the compressed frames (1-100)", (1, 100))
        self.publish_info = declare(self, "publish_camera_info", True, f"publish {TOPICS['camera_info']} (False "
                                    "when the MDE server publishes a calibration file's, camera_info_file)")
        self.compressed_pub = self.create_publisher(CompressedImage, TOPICS["image_compressed"],
                                                    topic_qos(TOPICS["image_compressed"])) \
            if self.compressed_format else None
        self.image_pub = self.create_publisher(Image, TOPICS["image"], topic_qos(TOPICS["image"]))
        self.info_pub = self.create_publisher(CameraInfo, TOPICS["camera_info"], topic_qos(TOPICS["camera_info"]))
        self.gt_pub = self.create_publisher(Image, TOPICS["ground_truth"], topic_qos(TOPICS["ground_truth"]))
        self.scene_pub = self.create_publisher(String, TOPICS["scene"], topic_qos(TOPICS["scene"]))
        self.status_pub = self.create_publisher(DiagnosticArray, TOPICS["status"], topic_qos(TOPICS["status"]))
        self.create_service(Trigger, "~/next_scene", self.on_next_scene)
        self.create_service(Trigger, "~/next_view", self.on_next_view)
        self.load_scene()
        Diagnostics(self, lambda: (OK, f"streaming scene {self.seed} view {self.view} at {self.width}x{self.height}"))
        self.create_timer(self.period_s, self.publish_frame)

    def load_scene(self) -> None:
        """Render the current seed once (a static camera republishes it), or start the moving camera's stream."""
        self.scene = make_scene(self.seed, self.view, kind=self.scene_kind, fov_deg=self.fov_deg)
        if self.ahead is not None:
            self.ahead.close()
            self.ahead = None
        if self.camera_speed > 0.0:
            camera = MovingCamera(self.scene, self.width, self.height, self.camera_speed, self.camera_renderer)
            self.stream_start_ns = self.get_clock().now().nanoseconds
            self.ahead = RenderAhead(camera.frame_at, self.period_s,
                                     lambda: (self.get_clock().now().nanoseconds - self.stream_start_ns) * 1e-9)
        else:
            self.frame = render_frame(self.scene, self.width, self.height)
        self.scene_pub.publish(String(data=scene_to_json(self.scene)))
        stamp = self.get_clock().now().to_msg()
        self.status_pub.publish(status_message(stamp, ScenePublisherStatus(seed=self.seed, view=self.view,
                                                                           width=self.width, height=self.height)))
        self.get_logger().info(f"scene seed {self.seed} view {self.view} at {self.width}x{self.height}")

    def publish_frame(self) -> None:
        now = self.get_clock().now()
        if self.ahead is None:
            frame = self.frame
        else:                        # the newest frame rendered for a tick up to now, stamped with its pose's time
            ready = self.ahead.take(self.ahead.tick())
            if ready is None:
                return               # the renderer is behind the rate: the stream goes at the renderer's
            k, frame = ready
            now = Time(nanoseconds=self.stream_start_ns + round(k * self.period_s * 1e9),
                       clock_type=now.clock_type)
        hdr = header(now.to_msg())
        self.image_pub.publish(numpy_to_image(frame.rgb, "rgb8", hdr))
        if self.compressed_pub is not None:
            self.compressed_pub.publish(numpy_to_compressed(frame.rgb, self.compressed_format, hdr,
                                                            self.jpeg_quality))
        if self.publish_info:
            self.info_pub.publish(camera_info(frame.camera, hdr))
        self.gt_pub.publish(numpy_to_image(frame.depth, "32FC1", hdr))

    def destroy_node(self) -> None:
        if self.ahead is not None:
            self.ahead.close()
        super().destroy_node()

    def on_next_scene(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.seed += 1
        self.load_scene()
        response.success, response.message = True, f"scene seed {self.seed}"
        return response


    def on_next_view(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """The next camera view of the same anatomy (of a mesh: the camera moves to another place along its lumen)."""
        self.view += 1
        self.load_scene()
        response.success, response.message = True, f"scene seed {self.seed} view {self.view}"
        return response


def main(args=None) -> int:
    return run_node(ScenePublisher, args)


if __name__ == "__main__":
    raise SystemExit(main())
