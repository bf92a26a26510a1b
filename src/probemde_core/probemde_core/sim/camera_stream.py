"""A simulated camera moving through its scene at a camera's frame rate: the pose along the scene's view path
(view_path.py) at time t, and the frame seen from it, by the fast surface renderer (stream_render.py, the
default) or by the scene's own renderer; and frames of the coming ticks rendered ahead in background threads.

Every frame is a pure function of its time t since the stream began (pose, image, ground-truth depth and sensor
noise), so rendering ahead, in any thread or order, gives the frames a serial loop would. What the scene
publisher streams with ``camera_speed_m_s`` > 0; ``python -m bench.camera_rate`` measures it.
"""
from __future__ import annotations

import math
import threading
import time
from typing import Any, Callable

import numpy as np

from ..validation import check_float, check_int
from .frame import Frame
from .scene import render_frame
from .stream_render import SURFACE_PITCH_MM, SurfaceRenderer
from .view_path import ViewPath

__all__ = ["MovingCamera", "RenderAhead", "CAMERA_RENDERERS", "MAX_CAMERA_SPEED_M_S"]

#: how the moving camera's frames are made: the scene's surface mesh ray-cast (stream_render) or the scene's own
#: renderer (the airway's sphere tracer), every frame
CAMERA_RENDERERS = ("mesh", "trace")
#: the fastest camera [m/s] (an endoscope is pushed at mm to cm per second)
MAX_CAMERA_SPEED_M_S = 1.0


class MovingCamera:
    """The camera of ``scene`` moving along the scene's view path at ``speed_m_s`` (out along the lumen, back, out
    again), rendering width x height frames with ``renderer`` (CAMERA_RENDERERS). The scene source must offer
    ``view_path()`` and ``at_pose(camera_to_world_m)`` (the airway and mesh sources do)."""

    def __init__(self, scene: Any, width: int, height: int, speed_m_s: float, renderer: str = "mesh",
                 pitch_mm: float = SURFACE_PITCH_MM):
        self.speed_m_s = check_float(speed_m_s, "camera_speed_m_s", 0.0, MAX_CAMERA_SPEED_M_S, unit="m/s")
        self.width, self.height = check_int(width, "width", 1, 8192), check_int(height, "height", 1, 8192)
        if renderer not in CAMERA_RENDERERS:
            raise ValueError(f"camera_renderer = {renderer!r} is not one of {', '.join(CAMERA_RENDERERS)}")
        if not callable(getattr(scene, "view_path", None)) or not callable(getattr(scene, "at_pose", None)):
            raise ValueError(f"scene kind '{scene.kind}' has no view path (view_path, at_pose): its camera cannot "
                             "move (camera_speed_m_s must be 0)")
        self.scene, self.renderer = scene, renderer
        self.path: ViewPath = scene.view_path()
        self._surface = SurfaceRenderer(scene, width, height, pitch_mm) if renderer == "mesh" else None

    def distance_at(self, t_s: float) -> float:
        """How far [m] the camera has travelled along its path at time ``t_s`` [s] (speed * t)."""
        return self.speed_m_s * float(t_s)

    def pose_at(self, t_s: float) -> np.ndarray:
        """The camera pose (4x4 camera_optical -> world, metres) at time ``t_s`` [s]; at 0 the scene's own."""
        return self.path.pose_at(self.distance_at(t_s))

    def scene_at(self, t_s: float) -> Any:
        """The scene seen from the camera at time ``t_s``: the same anatomy and look, the pose moved (at the path's
        start the scene itself, to the last bit)."""
        if self.path.arc_at(self.distance_at(t_s)) == 0.0:
            return self.scene
        return self.scene.at_pose(self.pose_at(t_s))

    def frame_at(self, t_s: float) -> Frame:
        """The frame (rgb, ground-truth depth [m], camera, tissue; ``scene`` the scene at that pose) at time
        ``t_s`` [s]; its sensor noise is drawn anew for every t (the microsecond numbers the draw)."""
        scene = self.scene_at(t_s)
        if self._surface is None:
            return render_frame(scene, self.width, self.height)
        frame = self._surface.render(self.pose_at(t_s), int(round(float(t_s) * 1e6)))
        frame.scene = scene
        return frame


class RenderAhead:
    """A camera's frames ``render(k * period_s)`` for the ticks k of ``clock`` (seconds; tick 0 at construction),
    rendered by one background thread (the renderers' kernels release the GIL) while the caller publishes. Each
    render is for the first tick after it will be done (by the last render's duration), never one before the
    last's, so it is ready by its tick and its pose's time is its publication's; at most ``ahead`` ready frames
    wait. A renderer slower than the ticks gives a stream at its own rate (in whole ticks), no render in vain."""

    def __init__(self, render: Callable[[float], Frame], period_s: float,
                 clock: Callable[[], float] = time.monotonic, ahead: int = 2):
        self.period_s = check_float(period_s, "period_s", 0.0, 3600.0, lo_open=True, unit="s")
        self.ahead = check_int(ahead, "ahead", 1, 16)
        self._render, self._clock = render, clock
        self._start = clock()
        self._ready: list[tuple[int, Frame]] = []
        self._error: BaseException | None = None
        self._stop = False
        self._cond = threading.Condition()
        self._thread = threading.Thread(target=self._produce, name="render_ahead", daemon=True)
        self._thread.start()

    def tick(self) -> int:
        """The tick nearest the clock's time now."""
        return max(0, round((self._clock() - self._start) / self.period_s))

    def _produce(self) -> None:
        last, took = -1, 0.0
        try:
            while True:
                with self._cond:
                    self._cond.wait_for(lambda: self._stop or len(self._ready) < self.ahead)
                    if self._stop:
                        return
                k = max(last + 1, math.ceil((self._clock() - self._start + took) / self.period_s - 1e-9))
                began = self._clock()
                frame = self._render(k * self.period_s)
                took, last = self._clock() - began, k
                with self._cond:
                    self._ready.append((k, frame))
                    self._cond.notify_all()
        except BaseException as exc:          # handed to the caller: a stream that stopped must say why
            with self._cond:
                self._error = exc
                self._cond.notify_all()

    def take(self, k: int) -> tuple[int, Frame] | None:
        """The newest ready frame of a tick <= ``k`` and its tick (older ready ones dropped), or None while none
        is ready; a render's error is raised here."""
        with self._cond:
            if self._error is not None:
                raise self._error
            due = [item for item in self._ready if item[0] <= k]
            if not due:
                return None
            self._ready = [item for item in self._ready if item[0] > k]
            self._cond.notify_all()
            return due[-1]

    def next(self, timeout_s: float | None = None) -> tuple[int, Frame]:
        """The next ready frame and its tick, waiting for it (TimeoutError after ``timeout_s``)."""
        with self._cond:
            if not self._cond.wait_for(lambda: self._ready or self._error is not None, timeout_s):
                raise TimeoutError(f"no frame rendered within {timeout_s} s")
            if self._error is not None:
                raise self._error
            item = self._ready.pop(0)
            self._cond.notify_all()
            return item

    def close(self) -> None:
        """Stop rendering: the thread ends after the frame it is on."""
        with self._cond:
            self._stop = True
            self._cond.notify_all()
