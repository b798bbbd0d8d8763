"""Scene format v1: the input contract (see docs/scene-format.md)."""

from drops_core.scene.format import Scene, SceneView, load_scene, resolve_scene, write_scene
from drops_core.scene.spec import CAMERA_SCHEMA, GT_TRACK_SCHEMA, SPLITS

__all__ = [
    "CAMERA_SCHEMA",
    "GT_TRACK_SCHEMA",
    "SPLITS",
    "Scene",
    "SceneView",
    "load_scene",
    "resolve_scene",
    "write_scene",
]
