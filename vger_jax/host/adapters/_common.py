"""What the real-model adapters share: weight paths, lazy imports, image preparation, and the
pure-numpy geometry that turns upstream arrays into the interface's values.

Nothing here imports torch. The model-calling half of each adapter imports torch and the
upstream package inside its methods (``_import``), after the weight paths have been checked
(``resolve_weights``), so a missing file is reported at once, on any machine.

Pixel conventions. The interface puts the centre of the top-left pixel at (0.5, 0.5) (pixel
edges at integers); Seva does the same (``seva.geometry.get_image_grid`` adds 0.5). DUSt3R
(``dust3r.utils.geometry.xy_grid``, ``depthmap_to_camera_coordinates``) and VGGT
(``vggt.utils.geometry.depth_to_cam_coords_points``) put pixel (u, v)'s centre at the integer
(u, v), with the principal point at (W/2, H/2). Both describe the same rays when the principal
point is moved by +0.5 (``intrinsics_from_integer_pixel_centres``).
"""

from __future__ import annotations

import importlib
import logging
import os
import sys
import warnings
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from vger_jax.host.interface import Cameras, Reconstruction

log = logging.getLogger("vger_jax.host.adapters")

# Environment variables the adapters read when no path is given to the constructor.
ENV_SEVA_WEIGHTS = "VGER_SEVA_WEIGHTS"
ENV_SEVA_VAE = "VGER_SEVA_VAE"
ENV_SEVA_CLIP = "VGER_SEVA_CLIP"
ENV_DUST3R_WEIGHTS = "VGER_DUST3R_WEIGHTS"
ENV_DUST3R_REPO = "VGER_DUST3R_REPO"
ENV_VGGT_WEIGHTS = "VGER_VGGT_WEIGHTS"
ENV_DEPTH_ANYTHING_WEIGHTS = "VGER_DEPTH_ANYTHING_WEIGHTS"
ENV_DEPTH_ANYTHING_REPO = "VGER_DEPTH_ANYTHING_REPO"

# Frames given to a reconstructor are resized (with a warning) into this range of sides before
# the upstream preprocessing, which then brings them to the model's own working size. Every
# model here works at ~512 px; a frame above MAX_SIDE costs I/O and memory for nothing, one
# below MIN_SIDE cannot fill a single 14 or 16 px patch row after the upstream resize.
MIN_SIDE = 32
MAX_SIDE = 4096
# DUSt3R was trained on 4:3 ... 3.2:1 crops (512x384 ... 512x160), VGGT on 518 px wide frames of
# similar shapes; far more elongated frames round to zero patch rows in their preprocessing.
MAX_ASPECT = 4.0


class MissingWeightsError(FileNotFoundError):
    """A weight file or folder an adapter needs is not given or not there."""


class MissingPackageError(ImportError):
    """torch or an upstream model package is not importable."""


TORCH_INSTALL = "pip install torch torchvision (see https://pytorch.org/get-started/locally/ for the CUDA build)"


def use_local_files_only() -> None:
    """Makes Hugging Face libraries fail at once on a missing local file instead of trying the
    network: sets HF_HUB_OFFLINE=1 and TRANSFORMERS_OFFLINE=1 (also inside an already
    imported huggingface_hub, which reads the variable once, on import)."""
    os.environ["HF_HUB_OFFLINE"] = "1"
    os.environ["TRANSFORMERS_OFFLINE"] = "1"
    hub = sys.modules.get("huggingface_hub.constants")
    if hub is not None and hasattr(hub, "HF_HUB_OFFLINE"):
        hub.HF_HUB_OFFLINE = True  # pyright: ignore[reportAttributeAccessIssue]  (a module attribute that huggingface_hub defines)


def resolve_weights(
    value: str | os.PathLike | None,
    env_var: str,
    *,
    what: str,
    option: str,
    how_to_get: str,
    kind: str = "file",
    required: Sequence[str] = (),
) -> Path:
    """The local path of a weight file or folder, checked to exist; no torch import.

    Args:
      value: the path given to the constructor (or by the CLI), or None to read ``env_var``.
      env_var: the environment variable read when ``value`` is None.
      what: what the weights are, for the message ("DUSt3R weights").
      option: how to pass them, e.g. "--weights PATH or weights=PATH".
      how_to_get: where to download them.
      kind: "file", "dir", or "file-or-dir".
      required: for a folder, files it must contain; each entry may list alternatives
        separated by "|" (one of them must exist).

    Raises MissingWeightsError naming the path (or the variable) and how to get the file.
    """
    origin = "given"
    if value is None or str(value) == "":
        value = os.environ.get(env_var) or None
        origin = f"from ${env_var}"
        if value is None:
            raise MissingWeightsError(
                f"{what}: no path given. Pass {option}, or set {env_var}=PATH. Get them: {how_to_get}"
            )
    path = Path(value).expanduser()
    if not path.exists():
        raise MissingWeightsError(f"{what}: {path} ({origin}) does not exist. Get it: {how_to_get}")
    if kind == "file" and not path.is_file():
        raise MissingWeightsError(f"{what}: {path} ({origin}) is a folder, expected a file. Get it: {how_to_get}")
    if kind == "dir" and not path.is_dir():
        raise MissingWeightsError(f"{what}: {path} ({origin}) is a file, expected a folder. Get it: {how_to_get}")
    if path.is_dir():
        for entry in required:
            names = entry.split("|")
            if not any((path / name).is_file() for name in names):
                raise MissingWeightsError(
                    f"{what}: folder {path} ({origin}) has no {' or '.join(names)}. Get it: {how_to_get}"
                )
    return path


def import_module(name: str, *, install: str, repo: str | os.PathLike | None = None):
    """Imports ``name``, first putting ``repo`` (a source checkout) on sys.path if given.

    Raises MissingPackageError that names the package, the underlying error (which may be a
    missing dependency of the package) and how to install it.
    """
    if repo is not None:
        repo = str(Path(repo).expanduser())
        if not Path(repo).is_dir():
            raise MissingPackageError(f"{name}: the source folder {repo} does not exist; {install}")
        if repo not in sys.path:
            sys.path.insert(0, repo)
    try:
        return importlib.import_module(name)
    except ImportError as err:
        raise MissingPackageError(f"{name} could not be imported ({err}). Install it: {install}") from err


def import_torch():
    return import_module("torch", install=TORCH_INSTALL)


# --------------------------------------------------------------------------- images


def to_rgb_uint8(image: np.ndarray, who: str) -> np.ndarray:
    """(H, W, 3) uint8 RGB from gray (H, W) / (H, W, 1), RGBA (composited on white, as Seva's
    and VGGT's loaders do) or float images in [0, 1]; each conversion is announced with a
    warning. Raises ValueError for anything else."""
    image = np.asarray(image)
    if image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[-1] not in (1, 3, 4)):
        raise ValueError(f"{who}: expected an (H, W, 3) RGB image, got shape {image.shape}")
    if image.dtype != np.uint8:
        if np.issubdtype(image.dtype, np.floating):
            if not np.all(np.isfinite(image)) or image.min() < 0.0 or image.max() > 1.0:
                raise ValueError(
                    f"{who}: a float image must lie in [0, 1], got range "
                    f"[{np.nanmin(image):g}, {np.nanmax(image):g}]; pass uint8 RGB instead"
                )
            warnings.warn(f"{who}: converted a {image.dtype} image in [0, 1] to uint8", stacklevel=3)
            image = np.round(image * 255.0).astype(np.uint8)
        else:
            raise ValueError(f"{who}: expected a uint8 (or float in [0, 1]) image, got {image.dtype}")
    if image.ndim == 2 or image.shape[-1] == 1:
        warnings.warn(f"{who}: converted a grayscale image to RGB", stacklevel=3)
        gray = image.reshape(image.shape[:2])
        return np.repeat(gray[..., None], 3, axis=-1)
    if image.shape[-1] == 4:
        warnings.warn(f"{who}: composited an RGBA image on white and dropped the alpha channel", stacklevel=3)
        rgb = image[..., :3].astype(np.float64)
        alpha = image[..., 3:].astype(np.float64) / 255.0
        return np.round(rgb * alpha + 255.0 * (1.0 - alpha)).astype(np.uint8)
    return np.ascontiguousarray(image)


def resize_image(image: np.ndarray, width: int, height: int) -> np.ndarray:
    """PIL resize of an (H, W, 3) uint8 image: Lanczos when shrinking, bicubic when enlarging."""
    from PIL import Image

    pil = Image.fromarray(image)
    shrink = width * height < image.shape[0] * image.shape[1]
    method = Image.Resampling.LANCZOS if shrink else Image.Resampling.BICUBIC
    return np.asarray(pil.resize((int(width), int(height)), method))


def fit_side_limits(
    image: np.ndarray, who: str, min_side: int = MIN_SIDE, max_side: int = MAX_SIDE, max_aspect: float = MAX_ASPECT
) -> tuple[np.ndarray, tuple[float, float]]:
    """Resizes an (H, W, 3) image so min_side <= each side and the longer side <= max_side,
    keeping the aspect ratio; warns when it resizes.

    Returns (image, (sx, sy)): the new image and the factors new/old along x and y, for
    ``scale_intrinsics``. Raises ValueError for an aspect ratio beyond ``max_aspect``.
    """
    h, w = image.shape[:2]
    aspect = max(w, h) / min(w, h)
    if aspect > max_aspect:
        raise ValueError(
            f"{who}: the image is {w}x{h} px, aspect ratio {aspect:.1f}:1; the models take at most "
            f"{max_aspect:g}:1 (crop it first)"
        )
    scale = 1.0
    if max(w, h) > max_side:
        scale = max_side / max(w, h)
    elif min(w, h) < min_side:
        scale = min_side / min(w, h)
    if scale == 1.0:
        return image, (1.0, 1.0)
    new_w, new_h = max(1, int(round(w * scale))), max(1, int(round(h * scale)))
    warnings.warn(
        f"{who}: resized a {w}x{h} px image to {new_w}x{new_h} px "
        f"({'longer side at most' if scale < 1 else 'shorter side at least'} "
        f"{max_side if scale < 1 else min_side} px)",
        stacklevel=3,
    )
    return resize_image(image, new_w, new_h), (new_w / w, new_h / h)


def prepare_frames(frames: np.ndarray, who: str) -> tuple[np.ndarray, tuple[float, float]]:
    """``fit_side_limits`` applied to every frame of an (N, H, W, 3) uint8 video."""
    frames = np.asarray(frames)
    first, factors = fit_side_limits(frames[0], who)
    if factors == (1.0, 1.0):
        return frames, factors
    h, w = first.shape[:2]
    return np.stack([first] + [resize_image(f, w, h) for f in frames[1:]]), factors


def write_png_frames(frames: np.ndarray, folder: str | os.PathLike) -> list[str]:
    """Writes (N, H, W, 3) uint8 frames as folder/000.png, 001.png, ... (the file lists that the
    upstream loaders read); returns the paths in order."""
    from PIL import Image

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    width = max(3, len(str(len(frames) - 1)))
    paths = []
    for i, frame in enumerate(np.asarray(frames)):
        path = folder / f"{i:0{width}d}.png"
        Image.fromarray(frame).save(path)
        paths.append(str(path))
    return paths


def read_png_frames(folder: str | os.PathLike, expected: int | None = None) -> np.ndarray:
    """(N, H, W, 3) uint8 RGB from folder/<number>.png, ordered by the number (Seva writes
    ``{i:03d}.png``, so 1000.png must follow 999.png, which a sort by name gets wrong).

    Raises ValueError when the folder holds no numbered PNG, a different count than
    ``expected``, or frames of different sizes.
    """
    from PIL import Image

    folder = Path(folder)
    numbered = []
    for path in folder.glob("*.png") if folder.is_dir() else []:
        if path.stem.isdigit():
            numbered.append((int(path.stem), path))
    if not numbered:
        raise ValueError(f"no numbered PNG frames in {folder}")
    numbered.sort()
    numbers = [n for n, _ in numbered]
    if numbers != list(range(numbers[0], numbers[0] + len(numbers))):
        raise ValueError(f"the frames in {folder} are not numbered consecutively: {numbers[:5]}...{numbers[-3:]}")
    if expected is not None and len(numbered) != expected:
        raise ValueError(f"expected {expected} frames in {folder}, found {len(numbered)}")
    frames = []
    for _, path in numbered:
        with Image.open(path) as img:
            frames.append(np.asarray(img.convert("RGB")))
    shapes = {f.shape for f in frames}
    if len(shapes) > 1:
        raise ValueError(f"the frames in {folder} have different sizes: {sorted(shapes)}")
    return np.stack(frames)


# --------------------------------------------------------------------------- geometry


def scale_intrinsics(K: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """Intrinsics after resizing the image by (sx, sy) (pixel edges at integers, so the
    principal point scales with the focal lengths)."""
    K = np.array(K, np.float64)
    K[..., 0, :] *= sx
    K[..., 1, :] *= sy
    return K


def crop_intrinsics(K: np.ndarray, left: float, top: float) -> np.ndarray:
    """Intrinsics after cropping ``left`` columns and ``top`` rows off the image."""
    K = np.array(K, np.float64)
    K[..., 0, 2] -= left
    K[..., 1, 2] -= top
    return K


def intrinsics_from_integer_pixel_centres(K: np.ndarray) -> np.ndarray:
    """Converts intrinsics in DUSt3R's / VGGT's pixel convention (pixel (u, v) centred at the
    integer (u, v)) to the interface's (centred at (u + 0.5, v + 0.5)): the same rays need the
    principal point moved by +0.5 px."""
    return crop_intrinsics(K, -0.5, -0.5)


def rigid_inverse(T: np.ndarray) -> np.ndarray:
    """(..., 4, 4) float64 inverse of rigid transforms given as (..., 3, 4) or (..., 4, 4)
    [R | t]: [R^T | -R^T t]. Works for w2c -> c2w and back."""
    T = np.asarray(T, np.float64)
    if T.shape[-2:] not in ((3, 4), (4, 4)):
        raise ValueError(f"rigid transforms must be (..., 3, 4) or (..., 4, 4), got {T.shape}")
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    out = np.zeros(T.shape[:-2] + (4, 4))
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    out[..., 3, 3] = 1.0
    return out


def homogeneous(T: np.ndarray) -> np.ndarray:
    """(..., 4, 4) float64 from (..., 3, 4) or (..., 4, 4) transforms."""
    T = np.asarray(T, np.float64)
    if T.shape[-2:] == (4, 4):
        return T.copy()
    if T.shape[-2:] != (3, 4):
        raise ValueError(f"transforms must be (..., 3, 4) or (..., 4, 4), got {T.shape}")
    out = np.zeros(T.shape[:-2] + (4, 4))
    out[..., :3, :] = T
    out[..., 3, 3] = 1.0
    return out


def unproject_depth(depth: np.ndarray, K: np.ndarray, c2w: np.ndarray) -> np.ndarray:
    """World points (S, H, W, 3) float64 of z-depth maps (S, H, W) seen by cameras with
    interface-convention intrinsics ``K`` (S, 3, 3) and camera-to-world ``c2w`` (S, 4, 4):
    pixel (u, v) is the ray through (u + 0.5, v + 0.5) and the point sits at depth z along the
    optical axis."""
    depth = np.asarray(depth, np.float64)
    S, H, W = depth.shape
    u, v = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    pix = np.stack([u, v, np.ones_like(u)], axis=-1)  # (H, W, 3)
    K_inv = np.linalg.inv(np.asarray(K, np.float64))  # (S, 3, 3)
    rays = np.einsum("sij,hwj->shwi", K_inv, pix)  # camera frame, z = 1
    cam = rays * depth[..., None]
    c2w = np.asarray(c2w, np.float64)
    return np.einsum("sij,shwj->shwi", c2w[:, :3, :3], cam) + c2w[:, None, None, :3, 3]


def maps_to_reconstruction(
    points: np.ndarray,
    colors: np.ndarray,
    confidence: np.ndarray | None,
    valid: np.ndarray,
    *,
    confidence_kind: str,
    cameras: Cameras | None,
    source: str,
    who: str,
) -> Reconstruction:
    """Flattens per-pixel maps (S, H, W, ...) into a Reconstruction of the ``valid`` pixels,
    tagged with the frame each came from. Raises ValueError when no pixel is valid."""
    points = np.asarray(points)
    valid = np.asarray(valid, bool) & np.all(np.isfinite(points), axis=-1)
    if confidence is not None:
        valid &= np.isfinite(confidence)
    if not valid.any():
        raise ValueError(f"{who} produced no valid point (every pixel has non-finite or non-positive depth)")
    frame = np.broadcast_to(np.arange(points.shape[0])[:, None, None], valid.shape)
    return Reconstruction(
        points=points[valid].astype(np.float32),
        colors=np.asarray(colors)[valid],
        confidence=None if confidence is None else np.asarray(confidence)[valid].astype(np.float32),
        confidence_kind=confidence_kind,
        frame_index=frame[valid].astype(np.int32),
        cameras=cameras,
        synthetic=False,
        source=source,
    )


def float_images_to_uint8(images: np.ndarray, value_range: tuple[float, float]) -> np.ndarray:
    """(S, 3, H, W) float images in ``value_range`` (the models' input tensors) -> (S, H, W, 3)
    uint8 colours."""
    lo, hi = value_range
    images = (np.asarray(images, np.float64) - lo) / (hi - lo)
    return np.round(np.clip(images, 0.0, 1.0) * 255.0).astype(np.uint8).transpose(0, 2, 3, 1)


def describe(values: Iterable[str]) -> str:
    return ", ".join(sorted(values))
