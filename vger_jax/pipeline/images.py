"""The input image: read any image file as RGB uint8 (conversions reported), crop and resize."""

from __future__ import annotations

import dataclasses
import os
import warnings
from pathlib import Path

import numpy as np

from vger_jax.pipeline.settings import MIN_IMAGE_SIDE, PipelineError
from vger_jax.storage import png_bytes, read_png

__all__ = ["InputImage", "load_image", "resize_image", "png_bytes", "read_png"]


@dataclasses.dataclass(frozen=True)
class InputImage:
    """The input image as the pipeline uses it: RGB uint8 (H, W, 3), and what was done to it."""

    rgb: np.ndarray
    source: str
    notes: tuple[str, ...] = ()


def _to_rgb(img) -> tuple[object, list[str]]:
    """A PIL image as RGB, and the conversions made (RGBA composited on white; 16-bit scaled)."""
    from PIL import Image

    mode, notes = img.mode, []
    if mode in ("RGBA", "LA") or (mode == "P" and "transparency" in img.info):
        rgba = img.convert("RGBA")
        background = Image.new("RGBA", rgba.size, (255, 255, 255, 255))
        img = Image.alpha_composite(background, rgba).convert("RGB")
        notes.append(f"converted {mode} to RGB (transparent pixels composited on white)")
    elif mode in ("I;16", "I;16B", "I;16L", "I"):
        arr = np.asarray(img, np.float64)
        scale = 255.0 / max(float(arr.max()), 1.0)
        img = Image.fromarray(np.clip(arr * scale, 0, 255).astype(np.uint8)).convert("RGB")
        notes.append(f"converted {mode} ({'16' if '16' in mode else '32'}-bit grayscale) to 8-bit RGB")
    elif mode != "RGB":
        img = img.convert("RGB")
        notes.append(
            f"converted {mode} to RGB" + (" (grayscale: the three channels are equal)" if mode in ("L", "1") else "")
        )
    return img, notes


def load_image(path: str | os.PathLike) -> InputImage:
    """Reads an image file as RGB uint8. Grayscale, palette and 16-bit images are converted;
    RGBA is composited on white; each conversion is reported in ``notes`` (and warned).

    Raises PipelineError (naming the file) when it does not exist, is not an image, or is
    smaller than ``MIN_IMAGE_SIDE`` pixels on a side.
    """
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    if not path.is_file():
        raise PipelineError(f"{path}: no such image file")
    try:
        with Image.open(path) as img:
            img.load()
            size = img.size
            converted, notes = _to_rgb(img)
            rgb = np.array(converted, np.uint8)
    except UnidentifiedImageError as err:
        raise PipelineError(f"{path}: not an image file that Pillow can read ({err})") from err
    except OSError as err:
        raise PipelineError(f"{path}: cannot read the image ({err})") from err
    if min(size) < MIN_IMAGE_SIDE:
        raise PipelineError(f"{path}: image is {size[0]}x{size[1]} pixels; need at least {MIN_IMAGE_SIDE} on each side")
    for note in notes:
        warnings.warn(f"{path}: {note}", stacklevel=2)
    return InputImage(rgb=rgb, source=str(path), notes=tuple(notes))


def resize_image(rgb: np.ndarray, width: int, height: int) -> tuple[np.ndarray, str | None]:
    """``rgb`` centre-cropped to the target aspect ratio and resized (Lanczos); returns the
    image and a note saying what was done (None when nothing was)."""
    from PIL import Image

    h, w = rgb.shape[:2]
    if (w, h) == (width, height):
        return rgb, None
    target = width / height
    if abs(w / h - target) > 1e-6:
        if w / h > target:
            new_w = int(round(h * target))
            x0 = (w - new_w) // 2
            rgb = rgb[:, x0 : x0 + new_w]
        else:
            new_h = int(round(w / target))
            y0 = (h - new_h) // 2
            rgb = rgb[y0 : y0 + new_h]
    out = np.array(Image.fromarray(rgb).resize((width, height), Image.Resampling.LANCZOS), np.uint8)
    return out, f"centre-cropped and resized {w}x{h} to {width}x{height}"
