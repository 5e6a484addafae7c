"""Synthetic scenes with exact geometry: primitives, the six-scene suite, and a renderer."""

from vger_jax.scenes.primitives import Part, upright_cylinder
from vger_jax.scenes.render import RenderedViews, SceneRenderer, render_views, scene_renderer
from vger_jax.scenes.scene import NormalizedField, NormalizedSignedField, Scene, field_in_normalized_frame
from vger_jax.scenes.suite import SCENE_NAMES, all_scenes, get_scene

__all__ = [
    "NormalizedField",
    "NormalizedSignedField",
    "Part",
    "RenderedViews",
    "SCENE_NAMES",
    "Scene",
    "SceneRenderer",
    "all_scenes",
    "field_in_normalized_frame",
    "get_scene",
    "render_views",
    "scene_renderer",
    "upright_cylinder",
]
