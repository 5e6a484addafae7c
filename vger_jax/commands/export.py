"""``vger export``: files other tools open, from the folders the other commands write.

``vger export mesh FIT_DIR --out mesh.ply|.obj|.glb [--level L] [--resolution N]``: the UDF's
iso-surface {f = L} (``vger_jax.exports.export_udf_mesh``); ``vger export transforms VIDEO_DIR
[--out transforms.json]``: the video's cameras for nerfstudio; ``vger export scene RUN_DIR [--out
scene.viser]``: the run as a viser recording and a self-contained ``scene.html`` beside it.

Every file is written atomically. A missing or wrong folder is a ``FileNotFoundError`` /
``ValueError`` naming it (the CLI exits 2). A file written into a run folder (or into the
source folder) is written under that folder's lock (``vger_jax.storage.run_folder_lock``), so
it never races a ``vger run`` writing the same folder.
"""

from __future__ import annotations

import contextlib
from contextlib import AbstractContextManager
from pathlib import Path

from vger_jax import layout
from vger_jax.storage import run_folder_lock


def _folder(path, what: str, marker: str, hint: str) -> Path:
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such folder (give {what})")
    if not path.is_dir():
        raise ValueError(f"{path}: not a folder (give {what})")
    if marker and not (path / marker).is_file():
        raise ValueError(f"{path}: not {what} (no {marker}); {hint}")
    return path


def _run_root(path: Path) -> Path | None:
    """The run folder (one with manifest.json or .stages/) that holds ``path``, if any."""
    for parent in list(path.resolve().parents)[:3]:
        if (parent / layout.MANIFEST_FILE).is_file() or (parent / layout.RECORDS_DIR).is_dir():
            return parent
    return None


def _lock(out: Path, source: Path, command: str) -> AbstractContextManager:
    """The lock to write ``out`` under: its run folder's, else the source folder's when ``out``
    is inside it, else none (a file of the user's own)."""
    root = _run_root(out)
    if root is None and source.resolve() in out.resolve().parents:
        root = source
    return run_folder_lock(root, command=command) if root is not None else contextlib.nullcontext()


def export_mesh_command(fit_dir, out, *, level: float | None = None, resolution: int = 128) -> dict:
    """The UDF of ``fit_dir`` (a ``vger fit`` folder or a run's ``udf/``) as a mesh file ``out``."""
    from vger_jax.exports.mesh import MESH_FORMATS, export_udf_mesh

    fit_dir = _folder(
        fit_dir,
        "a `vger fit` folder (or a run folder's udf/)",
        layout.UDF_META_FILE,
        "a run folder's field is in its udf/ subfolder",
    )
    out = Path(out)
    if out.suffix.lower() not in MESH_FORMATS:
        raise ValueError(f"{out}: a mesh is written as {', '.join(MESH_FORMATS)}, not {out.suffix or 'no extension'!r}")
    with _lock(out, fit_dir, "vger export mesh"):
        return export_udf_mesh(fit_dir, out, level=level, resolution=resolution)


def export_transforms_command(video_dir, out=None) -> Path:
    """nerfstudio ``transforms.json`` of ``video_dir`` (a run folder's video/; default out: inside it)."""
    from vger_jax.exports.nerfstudio import export_video_transforms

    video_dir = _folder(
        video_dir,
        "a run folder's video/ folder",
        layout.VIDEO_INFO_FILE,
        "give RUN/video, the folder with video.json and frames/",
    )
    target = Path(out) if out is not None else layout.VideoFolder(video_dir).transforms
    if target.is_dir():
        target = target / layout.TRANSFORMS_FILE
    with _lock(target, video_dir, "vger export transforms"):
        return export_video_transforms(video_dir, target)


def export_scene_command(run_dir, out=None, *, html: bool = True, mesh_resolution: int = 64) -> dict:
    """``scene.viser`` (default in ``run_dir``) and, with ``html``, ``scene.html`` beside it."""
    from vger_jax.exports.scene import export_viser_scene

    run_dir = _folder(run_dir, "a run folder (or a `vger fit`/`rollout`/`arm` folder)", "", "")
    target = Path(out) if out is not None else layout.RunFolder(run_dir).scene
    if target.suffix.lower() != ".viser":
        raise ValueError(f"{target}: the scene is written as a .viser file (scene.html goes beside it)")
    with _lock(target, run_dir, "vger export scene"):
        return export_viser_scene(run_dir, target, html=html, mesh_resolution=mesh_resolution)


__all__ = ["export_mesh_command", "export_scene_command", "export_transforms_command"]
