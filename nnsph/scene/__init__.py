"""Scene files: validated TOML descriptions of a domain, fluid blocks, obstacles, physics and time."""

from nnsph.scene.config import Scene, SceneError, load_scene, bundled_scenes, scene_to_toml

__all__ = ["Scene", "SceneError", "load_scene", "bundled_scenes", "scene_to_toml"]
