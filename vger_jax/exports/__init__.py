"""Exports that other tools open: the UDF's iso-surface as a mesh (PLY/OBJ/GLB), the video's
cameras as a nerfstudio ``transforms.json``, a run as a viser scene file (and a self-contained
HTML page), and a run's settings read back from its ``manifest.json`` to run it again.

Faces layer: these take paths and write files. ``exports.mesh`` and ``exports.nerfstudio`` need
no server; ``exports.scene`` starts a transient viser server to record the scene.
"""

from vger_jax.exports.manifest import ManifestError, image_from_manifest, read_manifest, settings_from_manifest
from vger_jax.exports.mesh import (
    Mesh,
    evaluate_field,
    export_udf_mesh,
    field_on_grid,
    isosurface_mesh,
    udf_mesh,
    write_mesh,
)
from vger_jax.exports.nerfstudio import (
    export_video_transforms,
    nerfstudio_transforms,
    opencv_to_opengl,
    write_transforms_json,
)
from vger_jax.exports.scene import export_viser_scene

__all__ = [
    "ManifestError",
    "Mesh",
    "evaluate_field",
    "export_udf_mesh",
    "export_video_transforms",
    "export_viser_scene",
    "field_on_grid",
    "image_from_manifest",
    "isosurface_mesh",
    "nerfstudio_transforms",
    "opencv_to_opengl",
    "read_manifest",
    "settings_from_manifest",
    "udf_mesh",
    "write_mesh",
    "write_transforms_json",
]
