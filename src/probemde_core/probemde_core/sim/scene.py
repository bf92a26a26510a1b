"""The scene-source door: what renderers' callers, the arms and the scene publisher need of a scene, and the
registry scene sources fill themselves (``@scene_source`` on the class; docs/ARCHITECTURE.md, "Adding a scene
source").

A scene is one camera view of one anatomy. Its JSON description carries a ``kind`` naming its source, so a
description published on the graph, stored with a dataset frame or written by ``probemde scene`` is rebuilt by
the right source. Descriptions without a ``kind`` (recorded before there were several sources) are airways.

Where scenes are drawn from seeds (datasets, benchmarks, the scene publisher), the source is named by a *scene
spec*: its kind alone (``airway``), or the kind with what it is drawn from and options,
``KIND:SOURCE?key=value&key=value`` (``mesh:airway.stl?units=mm&frame=LPS``), passed to its ``from_seed`` as
keywords (``source=...``, ``units=...``).
"""
from __future__ import annotations

import inspect
import json
from typing import Any, ClassVar, Protocol, Sequence, runtime_checkable

from ..camera import DEFAULT_FOV_DEG, PinholeCamera
from ..errors import SceneError
from ..validation import shown
from .frame import Frame

#: the source of descriptions that name none, and of seeds when no kind is asked for
DEFAULT_SCENE_KIND = "airway"

__all__ = ["Scene", "SeededView", "DEFAULT_SCENE_KIND", "scene_source", "scene_kinds", "scene_class",
           "parse_scene_spec", "make_scene", "scene_from_dict", "scene_from_json", "scene_to_json", "render_frame",
           "render_views", "Frame"]


@runtime_checkable
class Scene(Protocol):
    """One camera view of one anatomy, rendered and touched in the ``camera_optical`` frame (metres)."""

    kind: ClassVar[str]

    @property
    def seed(self) -> int: ...            # the scene's seed (its random streams are keyed by it)

    @property
    def view(self) -> int: ...            # the camera view within the scene

    def camera(self, width: int, height: int) -> PinholeCamera: ...

    def render(self, width: int, height: int) -> Frame: ...

    def signed_distance(self, points: Any) -> Any: ...   # (N, 3) m in camera_optical -> m, positive in the lumen

    def to_dict(self) -> dict[str, Any]: ...             # plain JSON with "kind"; ``from_dict`` rebuilds it

    @classmethod
    def from_dict(cls, d: Any) -> "Scene": ...

    @classmethod
    def from_seed(cls, seed: int, view: int = 0, fov_deg: float = DEFAULT_FOV_DEG) -> "Scene": ...


class SeededView:
    """The seed, view and camera of a scene source that keeps them in ``self.params`` ("seed", "view", "fov_deg")."""

    params: dict[str, Any]

    @property
    def seed(self) -> int:
        return int(self.params["seed"])

    @property
    def view(self) -> int:
        return int(self.params["view"])

    def camera(self, width: int, height: int) -> PinholeCamera:
        return PinholeCamera.from_fov(width, height, self.params["fov_deg"])


_SOURCES: dict[str, type] = {}
#: what a scene source must define (its seed and view are properties)
_REQUIRED = ("from_seed", "from_dict", "to_dict", "camera", "render", "signed_distance")


def scene_source(cls: type) -> type:
    """Class decorator: register a scene source under its ``kind`` (one name, one class)."""
    kind = getattr(cls, "kind", None)
    if not isinstance(kind, str) or not kind:
        raise TypeError(f"scene source {cls.__name__} needs a non-empty str 'kind'")
    missing = [m for m in _REQUIRED if not callable(getattr(cls, m, None))]
    if missing:
        raise TypeError(f"scene source {cls.__name__} lacks {', '.join(missing)} (sim.scene.Scene)")
    known = _SOURCES.get(kind)
    if known is not None and known is not cls and known.__qualname__ != cls.__qualname__:
        raise TypeError(f"scene kind '{kind}' is taken by {known.__module__}.{known.__qualname__}")
    _SOURCES[kind] = cls
    return cls


def scene_kinds() -> list[str]:
    """The registered scene sources' kinds, the default first."""
    return sorted(_SOURCES, key=lambda k: (k != DEFAULT_SCENE_KIND, k))


def parse_scene_spec(spec: str) -> tuple[str, dict[str, str]]:
    """A scene spec's kind and its keyword options: ``KIND[:SOURCE][?key=value&...]`` -> (KIND, {"source": SOURCE,
    key: value, ...})."""
    if not isinstance(spec, str) or not spec:
        raise SceneError(f"a scene spec is a kind such as '{DEFAULT_SCENE_KIND}' or KIND:SOURCE, got {shown(spec)}")
    kind, _, rest = spec.partition(":")
    source, _, query = rest.partition("?") if rest else ("", "", spec.partition("?")[2])
    kind = kind.partition("?")[0]
    options = {"source": source} if source else {}
    for item in filter(None, query.split("&")):
        key, eq, value = item.partition("=")
        if not eq or not key.isidentifier() or key == "source":
            raise SceneError(f"scene spec {shown(spec)}: options are key=value pairs after '?', got {shown(item)}")
        options[key] = value
    return kind, options


def scene_class(kind: str) -> type:
    """The source registered under ``kind`` (a kind or a scene spec); SceneError naming the known ones otherwise."""
    name = parse_scene_spec(kind)[0] if isinstance(kind, str) and kind else kind
    try:
        return _SOURCES[name]
    except (KeyError, TypeError):
        raise SceneError(f"unknown scene kind {shown(name)}; known: {', '.join(scene_kinds())}") from None


def make_scene(seed: int, view: int = 0, kind: str = DEFAULT_SCENE_KIND, fov_deg: float = DEFAULT_FOV_DEG) -> Scene:
    """The scene a source draws from ``seed`` (view ``view``); ``kind`` is a scene spec (its options go to the
    source's ``from_seed``)."""
    name, options = parse_scene_spec(kind)
    cls = scene_class(name)
    try:
        inspect.signature(cls.from_seed).bind(seed, view, fov_deg=fov_deg, **options)
    except TypeError:
        raise SceneError(f"scene kind '{name}' takes no option(s) {', '.join(sorted(options))} "
                         f"(scene spec {shown(kind)})") from None
    return cls.from_seed(seed, view, fov_deg=fov_deg, **options)


def scene_from_dict(d: Any) -> Scene:
    """Rebuild a scene from its JSON description, by the source its ``kind`` names."""
    if not isinstance(d, dict):
        raise SceneError("scene description must be a JSON object")
    return scene_class(d.get("kind", DEFAULT_SCENE_KIND)).from_dict(d)


def scene_from_json(text: str) -> Scene:
    try:
        d = json.loads(text)
    except json.JSONDecodeError as exc:
        raise SceneError(f"scene description is not valid JSON: {exc}") from None
    return scene_from_dict(d)


def scene_to_json(scene: Scene) -> str:
    """The compact JSON of a scene's description (what ``/probemde/scene`` carries)."""
    return json.dumps(scene.to_dict(), separators=(",", ":"))


def render_views(scenes: Sequence[Scene], width: int, height: int) -> list[Frame]:
    """Frames of several views of one anatomy at width x height, each carrying its scene: the source's own batched
    renderer where it offers one (an optional ``render_views`` classmethod), else one ``render`` each."""
    scenes = list(scenes)
    batched = getattr(type(scenes[0]), "render_views", None) if scenes else None
    frames = batched(scenes, int(width), int(height)) if batched is not None else \
        [s.render(int(width), int(height)) for s in scenes]
    for frame, scene in zip(frames, scenes):
        frame.scene = scene
    return frames


def render_frame(scene: Scene, width: int, height: int) -> Frame:
    """``scene``'s endoscope image and ground-truth depth (z in camera_optical, metres) at width x height."""
    frame = scene.render(int(width), int(height))
    frame.scene = scene
    if frame.rgb.shape != (height, width, 3) or frame.depth.shape != (height, width):
        raise SceneError(f"scene kind '{scene.kind}' rendered {frame.rgb.shape[1]}x{frame.rgb.shape[0]}, "
                         f"not the {width}x{height} asked for")
    return frame

