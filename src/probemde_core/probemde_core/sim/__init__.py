"""Scene sources and the simulated camera: the scene door (scene.py), the procedural airway, its compiled field,
rendering and shading.

Importing the package registers the built-in sources."""
from . import airway  # noqa: F401  (registers the 'airway' scene source)
from . import mesh_scene  # noqa: F401  (registers the 'mesh' scene source)
