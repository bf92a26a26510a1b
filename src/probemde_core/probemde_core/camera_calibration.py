"""A real camera's calibration: camera_info_manager's YAML (read and write, every value checked), undistortion onto
its pinhole camera, and decoding of sensor_msgs/CompressedImage data (JPEG, PNG) into RGB.

The undistorted camera of a calibration is the pinhole camera of its K with no distortion (cv2.undistort's
convention, R = I): the MDE server remaps each image onto it, so depth, targets and contacts all live in one pinhole
camera whose intrinsics are those of /camera/camera_info's K. P is kept and published as given, not used.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from .camera import PinholeCamera
from .errors import ProbeMDEError
from .validation import MAX_IMAGE_SIDE, check_int, is_int, is_number, shown


class CalibrationError(ProbeMDEError, ValueError):
    """A calibration (YAML or CameraInfo) or a compressed image that cannot be used; a ValueError too, as the
    nodes' message checks raise."""


#: distortion model -> the numbers of coefficients it takes (CameraInfo's names; 'none' and an empty d: no distortion)
DISTORTION_MODELS: dict[str, tuple[int, ...]] = {"plumb_bob": (0, 5), "rational_polynomial": (0, 5, 8, 12, 14),
                                                 "equidistant": (0, 4), "none": (0,)}
#: the largest |coefficient| a distortion model may have: beyond it the file is broken, not a lens
MAX_DISTORTION_COEFFICIENT = 1e6
_IDENTITY = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


def _numbers(value: Any, n: int, name: str) -> tuple[float, ...]:
    """``value`` as ``n`` finite floats; CalibrationError naming ``name`` otherwise."""
    items = list(value) if isinstance(value, (list, tuple, np.ndarray)) else None
    if items is None or len(items) != n or not all(is_number(x) for x in items):
        raise CalibrationError(f"calibration {name} = {shown(value, 80)} is not a list of {n} finite numbers")
    return tuple(float(x) for x in items)


@dataclass(frozen=True)
class CameraCalibration:
    """A monocular camera's calibration as in sensor_msgs/CameraInfo (k, r row-major 3x3; p 3x4; d per model)."""

    width: int
    height: int
    k: tuple[float, ...]
    distortion_model: str = "plumb_bob"
    d: tuple[float, ...] = ()
    r: tuple[float, ...] = _IDENTITY
    p: tuple[float, ...] = ()                    # () = [K | 0]
    camera_name: str = field(default="camera", compare=False)    # a label: equal geometry is one calibration
    undistorted: PinholeCamera = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        """CalibrationError with one line for a value no camera has: size, K (no skew, last row 0 0 1, focal
        lengths and principal point as PinholeCamera checks them), a model that is not in DISTORTION_MODELS or
        a d of another length, non-finite numbers, or an R other than the identity (a stereo rectification)."""
        for side, name in ((self.width, "image_width"), (self.height, "image_height")):
            check_int(side, f"calibration {name}", 1, MAX_IMAGE_SIDE, error=CalibrationError)
        k = _numbers(self.k, 9, "camera_matrix")
        if k[1] != 0.0 or k[3] != 0.0 or k[6:] != (0.0, 0.0, 1.0):
            raise CalibrationError(f"calibration camera_matrix {shown(list(k), 80)} is not [fx 0 cx; 0 fy cy; 0 0 1] "
                                   f"(a skew or a scaled last row is no pinhole camera)")
        if self.distortion_model not in DISTORTION_MODELS:
            raise CalibrationError(f"calibration distortion_model {shown(self.distortion_model)} is not one of "
                                   f"{', '.join(DISTORTION_MODELS)}")
        counts = DISTORTION_MODELS[self.distortion_model]
        d = tuple(self.d) if isinstance(self.d, (list, tuple, np.ndarray)) else self.d
        if not isinstance(d, tuple) or len(d) not in counts:
            raise CalibrationError(f"calibration distortion_coefficients {shown(self.d, 80)} do not fit "
                                   f"{self.distortion_model} ({' or '.join(map(str, counts))} coefficients)")
        d = _numbers(d, len(d), "distortion_coefficients")
        if any(abs(x) > MAX_DISTORTION_COEFFICIENT for x in d):
            raise CalibrationError(f"calibration distortion_coefficients {shown(list(d), 80)} exceed "
                                   f"{MAX_DISTORTION_COEFFICIENT:g} in magnitude")
        r = _numbers(self.r, 9, "rectification_matrix")
        if max(abs(a - b) for a, b in zip(r, _IDENTITY)) > 1e-9:
            raise CalibrationError(f"calibration rectification_matrix {shown(list(r), 80)} is not the identity: "
                                   f"a stereo rectification, which ProbeMDE does not apply (monocular: R = I)")
        p = (k[0], 0.0, k[2], 0.0, 0.0, k[4], k[5], 0.0, 0.0, 0.0, 1.0, 0.0) if not len(self.p) else \
            _numbers(self.p, 12, "projection_matrix")
        try:
            camera = PinholeCamera(int(self.width), int(self.height), k[0], k[4], k[2], k[5])
        except ValueError as exc:
            raise CalibrationError(f"calibration {exc}") from None
        if not isinstance(self.camera_name, str):
            raise CalibrationError(f"calibration camera_name {shown(self.camera_name)} is not a string")
        for name, value in (("width", int(self.width)), ("height", int(self.height)), ("k", k), ("d", d), ("r", r),
                            ("p", p), ("undistorted", camera)):
            object.__setattr__(self, name, value)

    @property
    def distorted(self) -> bool:
        """Whether images need undistortion: a non-zero distortion coefficient."""
        return any(x != 0.0 for x in self.d)

    @classmethod
    def from_pinhole(cls, camera: PinholeCamera, camera_name: str = "camera") -> "CameraCalibration":
        """The calibration of an undistorted pinhole camera (plumb_bob, zero coefficients)."""
        return cls(camera.width, camera.height, tuple(camera.k_matrix.reshape(-1)), "plumb_bob", (0.0,) * 5,
                   camera_name=camera_name)

    def to_yaml_dict(self) -> dict:
        """camera_info_manager's YAML layout (what camera_calibration writes)."""
        def matrix(rows: int, cols: int, data: tuple[float, ...]) -> dict:
            return {"rows": rows, "cols": cols, "data": [float(x) for x in data]}

        return {"image_width": self.width, "image_height": self.height, "camera_name": self.camera_name,
                "camera_matrix": matrix(3, 3, self.k), "distortion_model": self.distortion_model,
                "distortion_coefficients": matrix(1, len(self.d), self.d),
                "rectification_matrix": matrix(3, 3, self.r), "projection_matrix": matrix(3, 4, self.p)}

    @classmethod
    def from_yaml_dict(cls, doc: Any, where: str = "calibration") -> "CameraCalibration":
        """A calibration from camera_info_manager's YAML layout; CalibrationError naming ``where`` and the key."""
        if not isinstance(doc, dict):
            raise CalibrationError(f"{where} is not a camera_info_manager YAML mapping")
        missing = [key for key in ("image_width", "image_height", "camera_matrix") if key not in doc]
        if missing:
            raise CalibrationError(f"{where} lacks {', '.join(missing)}")

        def matrix(key: str, rows: int | None, cols: int | None) -> list | None:
            m = doc.get(key)
            if m is None:
                return None
            if not isinstance(m, dict) or not isinstance(m.get("data"), list):
                raise CalibrationError(f"{where}: {key} is not a mapping with rows, cols and a data list")
            for dim, want in (("rows", rows), ("cols", cols)):
                if want is not None and m.get(dim, want) != want:
                    raise CalibrationError(f"{where}: {key} has {dim} = {shown(m.get(dim))}, not {want}")
            if not all(is_int(m.get(dim, 0)) for dim in ("rows", "cols")) or \
                    ("rows" in m and "cols" in m and m["rows"] * m["cols"] != len(m["data"])):
                raise CalibrationError(f"{where}: {key} has {len(m['data'])} values, not rows x cols")
            return m["data"]

        d = matrix("distortion_coefficients", None, None)
        model = doc.get("distortion_model", "plumb_bob" if not d else None)
        if model is None:
            raise CalibrationError(f"{where} has distortion_coefficients but no distortion_model")
        try:
            return cls(doc["image_width"], doc["image_height"], tuple(matrix("camera_matrix", 3, 3)), model,
                       tuple(d or ()), tuple(matrix("rectification_matrix", 3, 3) or _IDENTITY),
                       tuple(matrix("projection_matrix", 3, 4) or ()), doc.get("camera_name", "camera"))
        except CalibrationError as exc:
            raise CalibrationError(f"{where}: {str(exc).removeprefix('calibration ')}") from None


def load_calibration(path: str | os.PathLike) -> CameraCalibration:
    """A camera_info_manager YAML file; CalibrationError (one line) if it is unreadable or a value is wrong."""
    where = f"camera info file '{path}'"
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise CalibrationError(f"cannot read {where}: {getattr(exc, 'strerror', None) or exc}") from None
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        line = getattr(getattr(exc, "problem_mark", None), "line", None)
        raise CalibrationError(f"{where} is not YAML" + (f" (line {line + 1})" if line is not None else "")) from None
    return CameraCalibration.from_yaml_dict(doc, where)


def save_calibration(calibration: CameraCalibration, path: str | os.PathLike) -> Path:
    """Write ``calibration`` as camera_info_manager YAML (what load_calibration reads back)."""
    path = Path(path)
    text = yaml.safe_dump(calibration.to_yaml_dict(), sort_keys=False, default_flow_style=None)
    path.write_text(text, encoding="utf-8")
    return path


class Undistorter:
    """Remaps images of a distorted calibration onto its undistorted pinhole camera (K, no distortion); the maps
    are computed once per calibration. Pixels whose source lies outside the image are black (``valid`` False)."""

    def __init__(self, calibration: CameraCalibration) -> None:
        self.calibration = calibration
        k = np.array(calibration.k, np.float64).reshape(3, 3)
        d = np.array(calibration.d, np.float64)
        size = (calibration.width, calibration.height)
        if calibration.distortion_model == "equidistant":
            self.map_x, self.map_y = cv2.fisheye.initUndistortRectifyMap(k, d.reshape(4, 1) if len(d) else
                                                                         np.zeros((4, 1)), np.eye(3), k, size,
                                                                         cv2.CV_32FC1)
        else:
            self.map_x, self.map_y = cv2.initUndistortRectifyMap(k, d, np.eye(3), k, size, cv2.CV_32FC1)
        w, h = size
        self.valid = ((self.map_x >= -0.5) & (self.map_x <= w - 0.5) & (self.map_y >= -0.5) & (self.map_y <= h - 0.5))

    @property
    def camera(self) -> PinholeCamera:
        return self.calibration.undistorted

    def __call__(self, image: np.ndarray) -> np.ndarray:
        """The undistorted image (same size and dtype); CalibrationError if its size is not the calibration's."""
        h, w = image.shape[:2]
        if (w, h) != (self.calibration.width, self.calibration.height):
            raise CalibrationError(f"image {w}x{h} does not match the calibration's "
                                   f"{self.calibration.width}x{self.calibration.height}")
        return cv2.remap(image, self.map_x, self.map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                         borderValue=0)


# ----------------------------------------------------------------------------- compressed images

#: the codecs sensor_msgs/CompressedImage data may be in
COMPRESSED_CODECS = ("jpeg", "png")
#: image encodings a compressed camera image may have had (image_transport's '<encoding>; <codec> compressed ...')
COMPRESSED_SOURCE_ENCODINGS = ("rgb8", "bgr8", "mono8", "rgba8", "bgra8")


def parse_compressed_format(fmt: str) -> tuple[str, str]:
    """(codec, channel order of the compressed data: 'rgb' or 'bgr') of a CompressedImage.format: 'jpeg', 'png',
    or image_transport's '<encoding>; <codec> compressed <encoding>' (e.g. 'rgb8; jpeg compressed bgr8')."""
    text = str(fmt).strip().lower()
    source, _, rest = text.partition(";") if ";" in text else ("", "", text)
    words = rest.split()
    codec = {"jpg": "jpeg"}.get(words[0], words[0]) if words else ""
    if codec not in COMPRESSED_CODECS or (len(words) > 1 and (words[1] != "compressed" or len(words) != 3)):
        raise CalibrationError(f"compressed image format {shown(fmt)} is not jpeg, png or image_transport's "
                               f"'<encoding>; <jpeg|png> compressed <encoding>'")
    source = source.strip()
    if source and source not in COMPRESSED_SOURCE_ENCODINGS:
        raise CalibrationError(f"compressed image of encoding {shown(source)} is no colour camera image "
                               f"({', '.join(COMPRESSED_SOURCE_ENCODINGS)})")
    packed = words[2] if len(words) == 3 else "bgr8"
    return codec, "rgb" if packed.startswith("rgb") else "bgr"


def decode_compressed(data: bytes, fmt: str) -> np.ndarray:
    """(H, W, 3) uint8 RGB of sensor_msgs/CompressedImage data; CalibrationError on a format or data that is not
    a JPEG or PNG camera image (grey images come back as three equal channels)."""
    codec, order = parse_compressed_format(fmt)
    buf = np.frombuffer(bytes(data), np.uint8)
    image = cv2.imdecode(buf, cv2.IMREAD_COLOR) if len(buf) else None
    if image is None or image.ndim != 3 or image.dtype != np.uint8:
        raise CalibrationError(f"compressed image data ({len(buf)} bytes) do not decode as {codec}")
    return np.ascontiguousarray(image[..., ::-1] if order == "bgr" else image)


def encode_compressed(rgb: np.ndarray, codec: str, jpeg_quality: int = 90) -> tuple[str, bytes]:
    """(format, data) of a sensor_msgs/CompressedImage of an RGB image, as image_transport's compressed plugin
    writes them ('rgb8; jpeg compressed bgr8'); ``jpeg_quality`` 1-100."""
    if codec not in COMPRESSED_CODECS:
        raise CalibrationError(f"compressed format {shown(codec)} is not one of {', '.join(COMPRESSED_CODECS)}")
    check_int(jpeg_quality, "jpeg_quality", 1, 100, error=CalibrationError)
    params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if codec == "jpeg" else [cv2.IMWRITE_PNG_COMPRESSION, 3]
    ok, buf = cv2.imencode(".jpg" if codec == "jpeg" else ".png", np.ascontiguousarray(rgb[..., ::-1]), params)
    if not ok:
        raise CalibrationError(f"cannot encode a {rgb.shape[1]}x{rgb.shape[0]} image as {codec}")
    return f"rgb8; {codec} compressed bgr8", buf.tobytes()
