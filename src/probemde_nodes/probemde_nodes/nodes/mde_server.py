"""MDE ensemble server: for each camera image and the measurements so far, publish the ensemble's
mean depth (32FC1, metres, REP 118), its camera info, the variance U and the gradient of U_total.

Every camera frame gets its outputs, stamped like that frame; the ensemble runs again only when the image
content or the sparse set changed (a static scene streams the cached prediction), so a stack that
subscribes late still receives depth. Depth, variance and their camera info come at ``output_resolution``
(the ensemble's grid, the camera's, or a given size; RGB-guided upsampling, probemde_core.model.upsample); the
gradient, the planner's signal, stays on the ensemble's grid.

Each prediction's map-sanity figure (probemde_core.model.map_sanity: how far it disagrees with its touches, and its
U_total over that of the same image without touches, predicted once per image) goes out in its status;
/diagnostics warns while it exceeds ``sanity_max_touch_residual`` or ``sanity_max_u_ratio`` (the arm driver
refuses such a map under its own limits).

With ``first_readers`` (node names; ``probemde session`` names its recorder, planner, arm driver, monitor, view),
the first prediction waits until those nodes' readers are in the graph and every reader of the outputs the
graph shows is matched (at most FIRST_READERS_WAIT_S): a server started together with its camera then cannot
publish its first depth before the recorder listens.

Real cameras: ``image_transport`` 'compressed' reads sensor_msgs/CompressedImage (JPEG, PNG) on
/camera/image_raw/compressed; ``camera_info_file`` (camera_info_manager YAML) replaces /camera/camera_info, and the
server publishes it there stamped like each image. A distorted calibration's images are undistorted onto the pinhole
camera of its K (probemde_core.camera_calibration), so depth, its camera info and every target and contact are of
that camera, whose intrinsics the arm driver reads from /camera/camera_info's K.
"""
from __future__ import annotations

import hashlib
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, PointCloud2
from std_srvs.srv import Trigger

from probemde_core.camera_calibration import CameraCalibration, Undistorter, load_calibration
from probemde_core.errors import ProbeMDEError
from probemde_core.validation import MAX_MEASUREMENT_DEPTH_M
from probemde_core.wire.contract import MDE_SERVER, TOPICS, ServerStatus
from probemde_core.model.ensemble import Ensemble
from probemde_core.model.map_sanity import MapSanity, MapSanityLimits, map_sanity
from probemde_core.model.sparse import contacts_on_grid
from probemde_core.resolution import OUTPUT_RESOLUTION_FORMS, output_size
from probemde_core.model.upsample import guided_upsample

from ..conversions import (calibration_from_info, calibration_info, camera_info, cloud_to_numpy, compressed_to_numpy,
                           header, image_to_numpy, numpy_to_image, stamp_ns, status_message)
from ..node_util import (ERROR, LATEST_FRAME_QOS, OK, WARN, Diagnostics, Throttled, camera_reader_qos, declare,
                         declare_sanity_limits, PRECISION_HELP, check_precision, run_node, topic_qos)

#: no camera image for this long: /diagnostics warns
STALE_CAMERA_S = 3.0
#: the first prediction waits at most this long (from the first image) for the first_readers to be matched
FIRST_READERS_WAIT_S = 10.0
#: the image transports the server reads (image_transport's names): raw sensor_msgs/Image or CompressedImage
IMAGE_TRANSPORTS = {"raw": "image", "compressed": "image_compressed"}


class MDEServer(Node):
    def __init__(self) -> None:
        super().__init__(MDE_SERVER)
        self.warn = Throttled(self.get_logger().warning)    # per-message warnings: one line per cause per 5 s
        weights = declare(self, "weights", "", "ensemble weights directory ('' = the shipped default)")
        device = declare(self, "device", "cpu", "torch device, e.g. cpu or cuda:0")
        precision = declare(self, "precision", "auto", PRECISION_HELP)
        self.output_resolution = declare(self, "output_resolution", "model",
                                         f"size of depth, variance and their camera info: {OUTPUT_RESOLUTION_FORMS}")
        output_size(self.output_resolution, (1, 1), (1, 1))     # a bad value stops the node here, before the load
        readers = declare(self, "first_readers", "", "comma-separated node names whose readers of the outputs must "
                          "be matched before the first prediction is published ('' = publish at once)")
        self.first_readers = {n.strip() for n in readers.split(",") if n.strip()}
        self.first_image_s = None                 # monotonic time of the first image (bounds the wait)
        self.published = False
        self.sanity_limits = MapSanityLimits(**declare_sanity_limits(
            self, "sanity_", "a prediction", "is warned about on /diagnostics"))
        transport = declare(self, "image_transport", "raw", f"camera images to read: 'raw' ({TOPICS['image']}) or "
                            f"'compressed' (JPEG or PNG sensor_msgs/CompressedImage on {TOPICS['image_compressed']})")
        if transport not in IMAGE_TRANSPORTS:
            raise ProbeMDEError(f"image_transport '{transport}' is not one of {', '.join(IMAGE_TRANSPORTS)}")
        self.image_topic = TOPICS[IMAGE_TRANSPORTS[transport]]
        info_file = declare(self, "camera_info_file", "", "camera_info_manager YAML of the camera, used for every "
                            f"image and published on {TOPICS['camera_info']} stamped like it (the camera driver then "
                            f"must not publish its own); '' = read {TOPICS['camera_info']}")
        self.calibration: CameraCalibration | None = None
        self.undistort: Undistorter | None = None
        if info_file:
            self.set_calibration(load_calibration(info_file))   # a bad file stops the node here, in one line
        self.ensemble = Ensemble.load(weights or None, device=device, precision=check_precision(precision))
        self.camera = None if self.calibration is None else self.calibration.undistorted
        self.points = np.zeros((0, 3))            # measured points in camera_optical [m]
        self.reset_offset = 0
        self.measurements_stamp = 0
        self.last_key = None
        self.last = None                          # (prediction, sparse count, predict_ms, sanity) of last_key
        self.reference = None                     # (image hash, U_total of that image without touches)
        self.last_output = None                   # (size, {'depth', 'variance'} at that size) of last_key
        self.depth_pub = self.create_publisher(Image, TOPICS["depth"], topic_qos(TOPICS["depth"]))
        self.info_pub = self.create_publisher(CameraInfo, TOPICS["depth_info"], topic_qos(TOPICS["depth_info"]))
        self.variance_pub = self.create_publisher(Image, TOPICS["variance"], topic_qos(TOPICS["variance"]))
        self.gradient_pub = self.create_publisher(Image, TOPICS["gradient"], topic_qos(TOPICS["gradient"]))
        self.status_pub = self.create_publisher(DiagnosticArray, TOPICS["status"], topic_qos(TOPICS["status"]))
        self.file_info_pub = None
        if info_file:
            self.file_info_pub = self.create_publisher(CameraInfo, TOPICS["camera_info"],
                                                       topic_qos(TOPICS["camera_info"]))
        else:
            self.create_subscription(CameraInfo, TOPICS["camera_info"], self.on_camera_info,
                                     camera_reader_qos(TOPICS["camera_info"]))
        self.create_subscription(PointCloud2, TOPICS["measurements"], self.on_measurements,
                                 topic_qos(TOPICS["measurements"]))
        self.create_subscription(CompressedImage if transport == "compressed" else Image, self.image_topic,
                                 self.on_image, LATEST_FRAME_QOS)   # predict on the newest
        self.create_service(Trigger, "~/reset", self.on_reset)
        self.last_image_s = None                  # monotonic time of the last camera image
        self.image_error = None                   # why the last image was refused, if it was
        self.diagnostics = Diagnostics(self, self.health)
        w, h = self.ensemble.resolution
        self.get_logger().info(f"ensemble of {self.ensemble.size} members at {w}x{h} ready")

    def health(self) -> tuple[bytes, str]:
        """WARN without a camera (no camera info, no images for STALE_CAMERA_S), on refused images, or while the
        first prediction waits for its readers."""
        if self.last_image_s is None:
            return WARN, f"no camera image yet on {self.image_topic}"
        missing = self.readers_missing() if self.first_readers and not self.published else []
        if missing:
            return WARN, f"first prediction waits for {', '.join(missing)}"
        age = time.monotonic() - self.last_image_s
        if age > STALE_CAMERA_S:
            return WARN, f"no camera image for {age:.0f} s"
        if self.camera is None:
            return WARN, f"images arrive but no camera info on {TOPICS['camera_info']}"
        if self.image_error is not None:
            return ERROR if self.last is None else WARN, f"refusing images: {self.image_error}"
        n = 0 if self.last is None else self.last[1]
        problem = None if self.last is None else self.last[3].problem(self.sanity_limits)
        if problem is not None:
            return WARN, f"the prediction from {n} measurement(s) is no map to trust: {problem}"
        return OK, f"predicting depth from {n} measurement(s)"

    def on_camera_info(self, msg: CameraInfo) -> None:
        try:
            calibration = calibration_from_info(msg)
        except ValueError as exc:
            self.warn(f"ignoring camera info: {exc}")
            return
        if calibration != self.calibration:
            self.set_calibration(calibration)

    def set_calibration(self, calibration: CameraCalibration) -> None:
        """Use ``calibration`` for the images to come: its undistortion maps are computed here, once."""
        self.calibration = calibration
        self.camera = calibration.undistorted
        self.undistort = Undistorter(calibration) if calibration.distorted else None
        if self.undistort is not None:
            self.get_logger().info(f"undistorting {calibration.width}x{calibration.height} images of the "
                                   f"{calibration.distortion_model} calibration onto its pinhole camera (K, no "
                                   f"distortion; {self.undistort.valid.mean():.1%} of its pixels see the image)")

    def on_measurements(self, msg: PointCloud2) -> None:
        try:
            cols = cloud_to_numpy(msg, ("x", "y", "z"))
        except ValueError as exc:
            self.warn(f"ignoring measurements: {exc}")
            return
        pts = np.stack([cols["x"], cols["y"], cols["z"]], axis=1).astype(np.float64)
        if len(pts) < self.reset_offset:          # the arm started a new set
            self.reset_offset = 0
        good = np.isfinite(pts).all(axis=1) & (pts[:, 2] > 0) & (pts[:, 2] <= MAX_MEASUREMENT_DEPTH_M)
        if not good.all():
            self.warn(f"dropping {int((~good).sum())} measurement(s) with non-finite values, z <= 0 or z > "
                      f"{MAX_MEASUREMENT_DEPTH_M:g} m")
        self.points = pts[good]
        self.measurements_stamp = stamp_ns(msg.header.stamp)

    def on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.reset_offset = len(self.points)
        self.last_key = None
        response.success, response.message = True, "sparse set cleared"
        return response

    def sparse_points(self, width: int, height: int) -> np.ndarray:
        """Measured points as (u, v, depth_m) on a width x height grid of the camera (that of the image given)."""
        pts = self.points[self.reset_offset:]
        sparse = contacts_on_grid(pts, self.camera.scaled(width, height))
        if len(sparse) < len(pts):
            self.warn(f"{len(pts) - len(sparse)} measurement(s) project outside the image")
        return sparse

    def readers_missing(self) -> list[str]:
        """What the first prediction still waits for: first_readers not yet reading /probemde/depth, and readers
        the graph shows on an output topic that its writer has not matched yet; empty once it may go out."""
        depth_readers = {i.node_name for i in self.get_subscriptions_info_by_topic(self.depth_pub.topic_name)}
        missing = [f"the readers of {name}" for name in sorted(self.first_readers - depth_readers)]
        unmatched = sum(max(0, len(self.get_subscriptions_info_by_topic(pub.topic_name)) - pub.get_subscription_count())
                        for pub in (self.depth_pub, self.info_pub, self.variance_pub, self.gradient_pub))
        return missing + ([f"{unmatched} reader(s) to match"] if unmatched else [])

    def hold_first(self) -> bool:
        """Whether the first prediction still waits for first_readers (never longer than FIRST_READERS_WAIT_S)."""
        if self.published or not self.first_readers:
            return False
        if self.first_image_s is None:
            self.first_image_s = time.monotonic()
        missing = self.readers_missing()
        if not missing:
            return False
        if time.monotonic() - self.first_image_s > FIRST_READERS_WAIT_S:
            self.get_logger().warning(f"publishing after {FIRST_READERS_WAIT_S:.0f} s without {', '.join(missing)}")
            return False
        return True

    def on_image(self, msg: Image | CompressedImage) -> None:
        self.last_image_s = time.monotonic()
        if self.file_info_pub is not None:       # the calibration file's camera info, stamped like the image
            self.file_info_pub.publish(calibration_info(self.calibration, msg.header))
        if self.camera is None or self.hold_first():
            self.diagnostics.update()
            return
        try:
            if isinstance(msg, CompressedImage):
                rgb = compressed_to_numpy(msg)
            else:
                rgb = image_to_numpy(msg, ("rgb8", "bgr8"))
            if rgb.shape[:2] != (self.camera.height, self.camera.width):
                raise ValueError(f"image {rgb.shape[1]}x{rgb.shape[0]} does not match camera info "
                                 f"{self.camera.width}x{self.camera.height}")
            if self.undistort is not None:
                rgb = self.undistort(rgb)
        except ValueError as exc:
            self.warn(f"ignoring image: {exc}")
            self.image_error = str(exc)
            self.diagnostics.update()
            return
        self.image_error = None
        image = hashlib.blake2b(rgb.tobytes(), digest_size=8).digest()
        key = (image, len(self.points) - self.reset_offset, self.measurements_stamp)
        if key != self.last_key:
            sparse = self.sparse_points(rgb.shape[1], rgb.shape[0])   # the ensemble maps them with the image
            t0 = time.perf_counter()
            pred = self.ensemble.predict(rgb, sparse)
            predict_ms = (time.perf_counter() - t0) * 1e3
            self.last = (pred, len(sparse), predict_ms, self.sanity(image, rgb, pred))
            self.last_key = key
            self.last_output = None
            computed = True
        else:
            computed = False                   # same image content and sparse set: the same prediction
        self.publish(msg.header.stamp, *self.last, computed, self.output_maps(rgb))
        self.published = True
        self.diagnostics.update()

    def sanity(self, image: bytes, rgb: np.ndarray, pred) -> MapSanity:
        """The map-sanity figure of a new prediction; the image's zero-touch U_total is predicted once per image."""
        if not len(pred.sparse_points):
            self.reference = (image, pred.u_total)
        elif self.reference is None or self.reference[0] != image:
            self.reference = (image, self.ensemble.predict(rgb, (), gradient=False).u_total)
        return map_sanity(pred, self.reference[1], pred.sparse_points, (rgb.shape[1], rgb.shape[0]))

    def output_maps(self, rgb: np.ndarray) -> tuple[tuple[int, int], dict[str, np.ndarray]]:
        """Depth and variance of the last prediction at output_resolution, upsampled once per prediction."""
        pred = self.last[0]
        size = output_size(self.output_resolution, self.ensemble.resolution, (self.camera.width, self.camera.height))
        if self.last_output is None or self.last_output[0] != size:
            maps = {"depth": pred.depth, "variance": pred.variance}
            if size != (pred.depth.shape[1], pred.depth.shape[0]):
                maps = guided_upsample(maps, rgb, size)
            self.last_output = (size, maps)
        return self.last_output

    def publish(self, stamp, pred, n_sparse: int, predict_ms: float, sanity: MapSanity, computed: bool,
                output: tuple[tuple[int, int], dict[str, np.ndarray]]) -> None:
        """Outputs stamped like the image they belong to, so every camera frame gets its depth."""
        (w, h), maps = output
        hdr = header(stamp)
        status = ServerStatus(image_stamp_ns=stamp_ns(stamp), measurements=n_sparse,
                              measurements_stamp_ns=self.measurements_stamp, u_total=pred.u_total,
                              predict_ms=predict_ms if computed else 0.0, computed=computed,
                              touch_residual_median=sanity.touch_residual_median,
                              touch_residual_max=sanity.touch_residual_max, u_ratio=sanity.u_ratio)
        self.status_pub.publish(status_message(self.get_clock().now().to_msg(), status))
        self.info_pub.publish(camera_info(self.camera.scaled(w, h), hdr))
        self.variance_pub.publish(numpy_to_image(maps["variance"].astype(np.float32), "32FC1", hdr))
        self.gradient_pub.publish(numpy_to_image(pred.gradient.astype(np.float32), "32FC1", hdr))
        self.depth_pub.publish(numpy_to_image(maps["depth"].astype(np.float32), "32FC1", hdr))


def main(args=None) -> int:
    return run_node(MDEServer, args)


if __name__ == "__main__":
    raise SystemExit(main())
