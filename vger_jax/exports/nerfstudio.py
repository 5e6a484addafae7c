"""The video's cameras as a nerfstudio ``transforms.json`` (its "nerfstudio-data" format).

nerfstudio reads: ``camera_model`` ("OPENCV" here, distortion 0), intrinsics ``fl_x, fl_y,
cx, cy`` (pixels) and image size ``w, h`` — top-level when every frame shares them, per frame
otherwise (a zooming camera path) — and ``frames``, each with ``file_path`` (relative to the
file's folder) and ``transform_matrix``: the 4x4 camera-to-world in the OpenGL / Blender
convention (x right, y up, z back: the camera looks along −z).

Our ``Cameras`` are OpenCV (x right, y down, z forward), so the camera's y and z axes flip:
``c2w_gl = c2w_cv @ diag(1, −1, −1, 1)`` (the centre is unchanged). The principal point needs
no shift: ours puts the centre of the top-left pixel at (0.5, 0.5), as nerfstudio's rays
(pixel index + 0.5) do. World units are the producer's (metres for the synthetic scenes,
arbitrary for a real video model's requested cameras).
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from vger_jax.storage import atomic_write_json

OPENCV_TO_OPENGL = np.diag([1.0, -1.0, -1.0, 1.0])  # right-multiplied: flips the camera's y and z axes
TRANSFORMS_FILE = "transforms.json"


def opencv_to_opengl(c2w: np.ndarray) -> np.ndarray:
    """(..., 4, 4) OpenCV camera-to-world -> OpenGL camera-to-world (same centre)."""
    return np.asarray(c2w, np.float64) @ OPENCV_TO_OPENGL


def nerfstudio_transforms(
    cameras: Any, file_paths: Sequence[str], *, synthetic: bool | None = None, source: str | None = None
) -> dict:
    """The ``transforms.json`` dict of ``cameras`` (a ``vger_jax.host.Cameras``: K (N, 3, 3),
    c2w (N, 4, 4) OpenCV, width, height) with one image path per camera. ``synthetic`` and
    ``source`` are recorded under ``vger_jax`` (nerfstudio ignores unknown keys)."""
    K = np.asarray(cameras.K, np.float64)
    c2w = np.asarray(cameras.c2w, np.float64)
    if len(file_paths) != len(K):
        raise ValueError(f"{len(K)} cameras but {len(file_paths)} image paths")
    intrinsics = np.stack([K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2]], axis=1)  # (N, 4) fx, fy, cx, cy
    if np.any(np.abs(K[:, 0, 1]) > 0):
        raise ValueError("cameras with skew (K[0, 1] != 0) have no nerfstudio camera model")
    shared = bool(np.allclose(intrinsics, intrinsics[:1], rtol=0.0, atol=1e-9))
    names = ("fl_x", "fl_y", "cx", "cy")
    out: dict = {"camera_model": "OPENCV"}
    if shared:
        out.update({n: float(v) for n, v in zip(names, intrinsics[0])})
    out.update({"w": int(cameras.width), "h": int(cameras.height), "k1": 0.0, "k2": 0.0, "p1": 0.0, "p2": 0.0})
    frames = []
    for i, (path, pose) in enumerate(zip(file_paths, opencv_to_opengl(c2w))):
        frame = {"file_path": str(path), "transform_matrix": pose.tolist()}
        if not shared:
            frame.update({n: float(v) for n, v in zip(names, intrinsics[i])})
        frames.append(frame)
    out["frames"] = frames
    out["vger_jax"] = {
        "convention": "transform_matrix: camera-to-world, OpenGL axes (x right, y up, z back)",
        "synthetic": synthetic,
        "source": source,
    }
    return out


def write_transforms_json(path: str | os.PathLike, cameras: Any, file_paths: Sequence[str], **kwargs) -> Path:
    """``nerfstudio_transforms(cameras, file_paths, **kwargs)`` written to ``path`` atomically
    (a folder means ``folder/transforms.json``)."""
    path = Path(path)
    if path.is_dir():
        path = path / TRANSFORMS_FILE
    return atomic_write_json(path, nerfstudio_transforms(cameras, file_paths, **kwargs))


def load_cameras_npz(path: str | os.PathLike):
    """``Cameras`` from a ``cameras.npz`` (K, c2w, width, height), as the pipeline writes them."""
    from vger_jax.host.interface import Cameras

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no cameras file")
    with np.load(path, allow_pickle=False) as z:
        missing = [k for k in ("K", "c2w", "width", "height") if k not in z.files]
        if missing:
            raise ValueError(f"{path}: missing arrays {missing} (has {sorted(z.files)})")
        return Cameras(K=z["K"], c2w=z["c2w"], width=int(z["width"]), height=int(z["height"]))


def export_video_transforms(video_dir: str | os.PathLike, out: str | os.PathLike | None = None) -> Path:
    """``transforms.json`` for a run's ``video/`` folder (video.json, frames/NNN.png,
    cameras.npz): the cameras every frame was requested at, paths relative to ``out``'s
    folder. out: default ``video_dir/transforms.json``. Returns the path written."""
    video_dir = Path(video_dir)
    meta_path = video_dir / "video.json"
    if not meta_path.is_file():
        raise FileNotFoundError(f"{video_dir}: not a video folder (no video.json)")
    meta = json.loads(meta_path.read_text())
    cameras_path = video_dir / "cameras.npz"
    if not cameras_path.is_file():
        raise ValueError(
            f"{video_dir}: the video has no cameras.npz (frames without known poses); nerfstudio needs a pose per frame"
        )
    cameras = load_cameras_npz(cameras_path)
    names = list(meta.get("frames") or [])
    if len(names) != len(cameras):
        raise ValueError(f"{meta_path}: {len(names)} frames but {cameras_path.name} has {len(cameras)} cameras")
    out = Path(out) if out is not None else video_dir / TRANSFORMS_FILE
    if out.is_dir():
        out = out / TRANSFORMS_FILE
    frames_dir = (video_dir / "frames").resolve()
    rel = Path(os.path.relpath(frames_dir, out.parent.resolve()))
    return write_transforms_json(
        out, cameras, [(rel / n).as_posix() for n in names], synthetic=meta.get("synthetic"), source=meta.get("source")
    )
