"""Real cameras without ROS: camera_info_manager YAML read back as written, bad values refused in one line,
undistortion putting points where the pinhole model does, and compressed images decoded (PNG exactly, JPEG close)."""
import cv2
import numpy as np
import pytest
import yaml

from probemde_core.camera import PinholeCamera
from probemde_core.camera_calibration import (CalibrationError, CameraCalibration, Undistorter, decode_compressed,
                                               encode_compressed, load_calibration, parse_compressed_format,
                                               save_calibration)
from probemde_core.sim.airway import AirwayScene
from probemde_core.sim.scene import render_frame
from probemde_core.wire.messages import calibration_from_info, camera_from_info

#: a camera_calibration-style plumb_bob calibration (a wide endoscope's barrel distortion)
K = (80.0, 0.0, 63.5, 0.0, 82.0, 47.5, 0.0, 0.0, 1.0)
D = (-0.3, 0.1, 0.001, -0.002, 0.0)
#: JPEG at quality 90 of a rendered airway (fine noisy texture, chroma subsampled): mean |difference| per channel
#: value stays below this (of 255; measured 4.6)
JPEG_MEAN_ABS_TOLERANCE = 6.0


def distorted() -> CameraCalibration:
    return CameraCalibration(128, 96, K, "plumb_bob", D, camera_name="endoscope")


def test_yaml_round_trip_and_camera_info_manager_layout(tmp_path):
    calib = distorted()
    path = save_calibration(calib, tmp_path / "cam.yaml")
    doc = yaml.safe_load(path.read_text())
    assert doc["camera_matrix"] == {"rows": 3, "cols": 3, "data": list(K)}
    assert doc["distortion_coefficients"]["cols"] == 5 and doc["projection_matrix"]["rows"] == 3
    back = load_calibration(path)
    assert back == calib and back.distorted
    assert back.undistorted == PinholeCamera(128, 96, 80.0, 82.0, 63.5, 47.5)
    assert not CameraCalibration.from_pinhole(back.undistorted).distorted


@pytest.mark.parametrize("edit, message", [
    (lambda d: d["camera_matrix"]["data"].__setitem__(0, float("nan")), "camera_matrix = (nan, 0.0"),
    (lambda d: d["camera_matrix"]["data"].__setitem__(4, -5.0), "camera fy = -5.0"),
    (lambda d: d["camera_matrix"]["data"].__setitem__(1, 0.5), "is not [fx 0 cx; 0 fy cy; 0 0 1]"),
    (lambda d: d.__setitem__("image_width", 0), "image_width = 0 is not an integer"),
    (lambda d: d.__setitem__("distortion_model", "fisheye_pro"), "distortion_model 'fisheye_pro' is not one of"),
    (lambda d: d["distortion_coefficients"].update(cols=3, data=[0.1, 0.2, 0.3]), "do not fit plumb_bob"),
    (lambda d: d["distortion_coefficients"]["data"].__setitem__(0, float("inf")), "not a list of 5 finite numbers"),
    (lambda d: d["rectification_matrix"].update(data=[0, -1, 0, 1, 0, 0, 0, 0, 1]), "is not the identity"),
    (lambda d: d.pop("camera_matrix"), "lacks camera_matrix"),
])
def test_bad_values_are_refused_in_one_line_naming_the_file(tmp_path, edit, message):
    doc = distorted().to_yaml_dict()
    edit(doc)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(CalibrationError, ) as err:
        load_calibration(path)
    text = str(err.value)
    assert message in text and "bad.yaml" in text and "\n" not in text, text


def test_unreadable_files_are_one_line(tmp_path):
    for content, message in (("camera_matrix: [1, 2", "is not YAML"), ("- 1\n- 2\n", "not a camera_info_manager")):
        (tmp_path / "x.yaml").write_text(content)
        with pytest.raises(CalibrationError, match=message):
            load_calibration(tmp_path / "x.yaml")
    with pytest.raises(CalibrationError, match="cannot read camera info file"):
        load_calibration(tmp_path / "missing.yaml")


class _Info:          # a CameraInfo as rosbags or rclpy give it: the same field names
    def __init__(self, calib: CameraCalibration):
        self.width, self.height, self.k, self.d = calib.width, calib.height, list(calib.k), list(calib.d)
        self.distortion_model, self.r, self.p = calib.distortion_model, list(calib.r), list(calib.p)


def test_camera_info_with_distortion_is_no_pinhole_camera():
    info = _Info(distorted())
    with pytest.raises(ValueError, match="plumb_bob' distortion .*no pinhole camera"):
        camera_from_info(info)
    assert calibration_from_info(info) == distorted()
    info.d = [0.0] * 5
    assert camera_from_info(info) == distorted().undistorted


@pytest.mark.parametrize("model, d", [("plumb_bob", D), ("rational_polynomial", (-0.3, 0.1, 0.001, -0.002, 0.0,
                                                                                0.01, 0.02, 0.0)),
                                      ("equidistant", (-0.05, 0.01, 0.0, 0.0))])
def test_undistortion_moves_points_to_where_the_pinhole_camera_puts_them(model, d):
    calib = CameraCalibration(128, 96, K, model, d)
    cam = calib.undistorted
    # points seen by the lens: their distorted pixels (cv2's model of the lens) carry a bright dot each
    rng = np.random.default_rng(0)
    angle = rng.uniform(0, 2 * np.pi, 12)               # off-centre, where a lens distorts
    uv_pin = np.column_stack([63.5 + 50 * np.cos(angle), 47.5 + 38 * np.sin(angle)])
    points = cam.back_project(uv_pin, np.full(12, 0.05))
    kk, dd = np.array(K).reshape(3, 3), np.array(d, np.float64)
    if model == "equidistant":
        uv_lens = cv2.fisheye.projectPoints(points.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), kk, dd)[0]
    else:
        uv_lens = cv2.projectPoints(points, np.zeros(3), np.zeros(3), kk, dd)[0]
    uv_lens = uv_lens.reshape(-1, 2)
    assert np.hypot(*(uv_lens - uv_pin).T).min() > 2.0, "the distortion moves every point by pixels"
    undistort = Undistorter(calib)
    # the maps: each undistorted pixel reads the lens pixel of its pinhole ray
    grid = np.stack(np.meshgrid(np.arange(0, 128, 7.0), np.arange(0, 96, 7.0)), -1).reshape(-1, 2)
    rays = cam.back_project(grid, np.ones(len(grid)))
    lens = (cv2.fisheye.projectPoints(rays.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), kk, dd)[0]
            if model == "equidistant" else cv2.projectPoints(rays, np.zeros(3), np.zeros(3), kk, dd)[0]).reshape(-1, 2)
    rows, cols = grid[:, 1].astype(int), grid[:, 0].astype(int)
    mapped = np.column_stack([undistort.map_x[rows, cols], undistort.map_y[rows, cols]])
    assert np.abs(mapped - lens).max() < 0.05
    # an image: a dot drawn where the lens sees a point lands where the pinhole camera puts it
    for (u, v), (u0, v0) in zip(uv_lens, uv_pin):
        image = np.zeros((96, 128), np.float32)
        cv2.circle(image, (int(round(u * 16)), int(round(v * 16))), 16, 1.0, -1, cv2.LINE_AA, shift=4)
        out = undistort(image)
        ys, xs = np.nonzero(out > 0.05)
        w = out[ys, xs]
        centre = np.array([np.sum(xs * w), np.sum(ys * w)]) / w.sum()
        # (a disc's centroid moves a little under the lens' stretch: within a pixel, a fraction of the distortion)
        assert np.hypot(*(centre - (u0, v0))) < min(1.0, 0.4 * np.hypot(u - u0, v - v0)), (model, centre, (u0, v0))
    with pytest.raises(CalibrationError, match="does not match the calibration's 128x96"):
        undistort(np.zeros((64, 64, 3), np.uint8))


def test_png_decodes_bit_exact_and_jpeg_within_tolerance():
    rgb = render_frame(AirwayScene.from_seed(200001), 64, 48).rgb
    fmt, data = encode_compressed(rgb, "png")
    assert fmt == "rgb8; png compressed bgr8"
    assert np.array_equal(decode_compressed(data, fmt), rgb)
    assert np.array_equal(decode_compressed(data, "png"), rgb)                 # a driver's plain 'png'
    fmt, data = encode_compressed(rgb, "jpeg", 90)
    back = decode_compressed(data, fmt)
    assert back.shape == rgb.shape and back.dtype == np.uint8
    assert np.abs(back.astype(int) - rgb).mean() < JPEG_MEAN_ABS_TOLERANCE
    raw = cv2.imencode(".png", rgb)[1].tobytes()              # RGB bytes packed as they are: 'compressed rgb8'
    assert np.array_equal(decode_compressed(raw, "rgb8; png compressed rgb8"), rgb)


@pytest.mark.parametrize("data, fmt, message", [
    (b"not an image at all", "jpeg", "do not decode as jpeg"),
    (b"", "png", r"\(0 bytes\) do not decode"),
    (b"x", "tiff", "is not jpeg, png"),
    (b"x", "16UC1; png compressed mono16", "no colour camera image"),
])
def test_undecodable_compressed_images_are_refused_clearly(data, fmt, message):
    with pytest.raises(CalibrationError, match=message):
        decode_compressed(data, fmt)


def test_compressed_formats():
    assert parse_compressed_format("jpeg") == ("jpeg", "bgr")
    assert parse_compressed_format("bgr8; jpeg compressed bgr8") == ("jpeg", "bgr")
    assert parse_compressed_format("mono8; png compressed mono8") == ("png", "bgr")
    assert parse_compressed_format("rgb8; png compressed rgb8") == ("png", "rgb")
