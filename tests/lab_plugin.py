"""A lab's own planner, touch sensor and scene source, as one plug-in module a test writes into a temporary folder
(tests/cli/test_plugins.py, tests/ros/test_plugin_session.py): the three doors, used from outside the project."""
import textwrap
from pathlib import Path

#: the module's name on PYTHONPATH
MODULE = "my_lab_doors"

PLUGIN = textwrap.dedent('''
    """A lab's own planner, touch sensor and scene source."""
    import numpy as np

    from probemde_core.camera import PinholeCamera
    from probemde_core.errors import SceneError
    from probemde_core.planning import Planner, register_planner
    from probemde_core.sensing.ground_truth import ground_truth_touch
    from probemde_core.sensing.touch_sensor import TouchSensor, register_touch_sensor
    from probemde_core.sim.frame import Frame
    from probemde_core.sim.scene import scene_source


    @register_planner
    class CentreFirst(Planner):
        """The free pixels nearest the image centre."""
        name, label, colour = "centre_first", "Centre First", "#123456"
        uncertainty_free = True

        def _select(self, prediction, free, n, generator, measured):
            vv, uu = np.nonzero(free)
            h, w = free.shape
            order = np.argsort(np.hypot(uu - (w - 1) / 2, vv - (h - 1) / 2), kind="stable")[:n]
            return np.stack([uu[order], vv[order]], axis=1)


    @register_touch_sensor
    class BiasedTouch(TouchSensor):
        """Ground truth read 1 mm deep."""
        probe, name = "biased_gt", "biased_touch"

        def toucher(self, frame, strategy):
            return lambda pixels: ground_truth_touch(frame, pixels) + np.array([0.0, 0.0, 1e-3])


    @scene_source
    class TiltedWall:
        """A textured plane in front of the camera, tilted about the camera's x axis."""
        kind = "tilted_wall"

        def __init__(self, seed, view=0, fov_deg=90.0):
            self._seed, self._view, self.fov_deg = int(seed), int(view), float(fov_deg)
            self.depth_m = 0.02 + 0.002 * (self._seed % 5)
            self.tilt_rad = 0.3

        seed = property(lambda self: self._seed)
        view = property(lambda self: self._view)

        @classmethod
        def from_seed(cls, seed, view=0, fov_deg=90.0):
            return cls(seed, view, fov_deg)

        @classmethod
        def from_dict(cls, d):
            if d.get("kind") != cls.kind:
                raise SceneError("not a tilted wall")
            return cls(d["seed"], d["view"], d["fov_deg"])

        def to_dict(self):
            return {"kind": self.kind, "seed": self._seed, "view": self._view, "fov_deg": self.fov_deg}

        def _normal(self):
            return np.array([0.0, np.sin(self.tilt_rad), np.cos(self.tilt_rad)])

        def camera(self, width, height):
            return PinholeCamera.from_fov(width, height, self.fov_deg)

        def render(self, width, height):
            cam = self.camera(width, height)
            vv, uu = np.mgrid[0:height, 0:width].astype(np.float64)
            rays = np.stack([(uu - cam.cx) / cam.fx, (vv - cam.cy) / cam.fy, np.ones_like(uu)], -1)
            depth = self.depth_m * self._normal()[2] / (rays @ self._normal())
            checker = ((uu // 8 + vv // 8) % 2).astype(np.uint8)
            rgb = np.stack([120 + 80 * checker, 60 + 40 * checker, 50 + 30 * checker], -1).astype(np.uint8)
            return Frame(rgb=rgb, depth=depth.astype(np.float32), camera=cam, tissue=np.ones_like(checker))

        def signed_distance(self, points):
            p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
            return (self.depth_m * self._normal()[2] - p @ self._normal()).reshape(np.shape(points)[:-1])
''')


def write_lab_plugin(folder: Path) -> Path:
    """Write the plug-in module into ``folder`` (to put on PYTHONPATH); the folder."""
    (folder / f"{MODULE}.py").write_text(PLUGIN)
    return folder
