"""Depth Anything V2 (DepthAnything/Depth-Anything-V2), the paper's single-view baseline, as a
``Reconstructor`` of the input frame alone.

Two kinds of checkpoint, and they must not be confused (their state dicts have the same keys;
only the head's last activation differs, so a wrong class loads silently):

* relative ("depth_anything_v2_vit{s,b,l,g}.pth", class in ``depth_anything_v2/dpt.py``):
  ReLU output, an affine-invariant *disparity* (inverse depth up to an unknown scale and
  shift). Turned into depth as  depth = 1 / (disparity + disparity_shift), rescaled so that
  the median depth of the valid pixels is ``median_depth``; the shift is unknown from one
  image and defaults to 0, the scale has no meaning (the pipeline normalises the cloud).
  Pixels with disparity + shift <= 0 (sky, "infinitely far") are dropped.
* metric ("depth_anything_v2_metric_{hypersim,vkitti}_vit*.pth", class in
  ``metric_depth/depth_anything_v2/dpt.py``): sigmoid x ``max_depth``, z-depth in metres
  (max_depth 20 for the indoor Hypersim models, 80 for the outdoor Virtual KITTI ones), used
  as is (``metric_depth/depth_to_pointcloud.py`` unprojects it as z-depth).

The kind, encoder and max_depth are read from the file name unless given. The relative and
metric classes live in two folders of one clone that both define the package
``depth_anything_v2``; ``repo`` names the clone and the adapter imports from ``repo`` or
``repo/metric_depth`` accordingly, and checks the class it got (the metric one takes
``max_depth``).

Unprojection needs intrinsics, which one image does not give: ``K`` (pixels of the input
frame) if given, else a centred pinhole with ``fov_deg`` across the longer side, else the
video's own camera of frame 0 if it has one, else a centred pinhole with Seva's default 54
degrees — the choice is written into ``source``. Points are in the camera frame of the input
view (c2w = identity); colours are the input pixels.

The model-calling half uses the model's own ``image2tensor`` (Resize to ``input_size`` with
``keep_aspect_ratio`` / multiple of 14, ImageNet normalisation; the input is BGR as from
cv2.imread) and the body of ``infer_image`` (forward, bilinear resize back to the frame size)
with the device made explicit (``infer_image`` picks cuda/mps/cpu by itself).

Through ``transformers`` (``pip install "vger_jax[depth-anything]"`` and torch; no clone):
``weights`` may instead be a Hugging Face hub-format folder, as ``huggingface-cli download
depth-anything/Depth-Anything-V2-Small-hf --local-dir DIR`` writes it (config.json +
model.safetensors, and usually preprocessor_config.json), loaded with
``DepthAnythingForDepthEstimation.from_pretrained(DIR, local_files_only=True)`` under
HF_HUB_OFFLINE=1. config.json says the kind (``depth_estimation_type``, "relative" when
absent) and ``max_depth``; the head is the same as upstream's (ReLU disparity, or sigmoid x
max_depth metres), so the conversions above apply unchanged. The pre- and post-processing
are numpy here, written after transformers' ``DPTImageProcessor`` and tested against it:
``hub_input_shape`` / ``hub_preprocess`` (bicubic PIL resize to the size
``get_resize_output_image_size`` picks, keeping the aspect ratio, "scale as little as
possible", sides multiples of 14; rescale 1/255; ImageNet mean/std; settings from
preprocessor_config.json when the folder has one) and ``resize_prediction`` (the predicted
map back to the frame size, as ``post_process_depth_estimation``: PyTorch's bicubic,
align_corners=False).
"""

from __future__ import annotations

import inspect
import json
import math
import os
import re
import sys
import types
from pathlib import Path

import numpy as np

from vger_jax.host.adapters._common import (
    ENV_DEPTH_ANYTHING_REPO,
    ENV_DEPTH_ANYTHING_WEIGHTS,
    MissingPackageError,
    fit_side_limits,
    import_module,
    import_torch,
    maps_to_reconstruction,
    resolve_weights,
    scale_intrinsics,
    unproject_depth,
    use_local_files_only,
)
from vger_jax.host.cameras import DEFAULT_FOV_DEG, intrinsics_from_fov
from vger_jax.host.interface import CONFIDENCE_KIND_NONE, Cameras, Reconstruction, Video

DEPTH_ANYTHING_INSTALL = (
    "git clone https://github.com/DepthAnything/Depth-Anything-V2 && pip install -r Depth-Anything-V2/requirements.txt, "
    f"then pass repo=<clone> or set {ENV_DEPTH_ANYTHING_REPO}=<clone> (it has no pip package)"
)
DEPTH_ANYTHING_HOW_TO_GET = (
    "relative: https://huggingface.co/depth-anything/Depth-Anything-V2-Large/resolve/main/depth_anything_v2_vitl.pth ; "
    "metric: https://huggingface.co/depth-anything/Depth-Anything-V2-Metric-Hypersim-Large/resolve/main/"
    "depth_anything_v2_metric_hypersim_vitl.pth (indoor; VKITTI for outdoor)"
)
# The encoders' decoder settings, from the repository's README / run.py model_configs.
DEPTH_ANYTHING_CONFIGS = {
    "vits": {"encoder": "vits", "features": 64, "out_channels": [48, 96, 192, 384]},
    "vitb": {"encoder": "vitb", "features": 128, "out_channels": [96, 192, 384, 768]},
    "vitl": {"encoder": "vitl", "features": 256, "out_channels": [256, 512, 1024, 1024]},
    "vitg": {"encoder": "vitg", "features": 384, "out_channels": [1536, 1536, 1536, 1536]},
}
# metric_depth/README.md: max_depth 20 for the indoor (Hypersim) models, 80 for outdoor (VKITTI).
METRIC_MAX_DEPTH = {"hypersim": 20.0, "vkitti": 80.0}
DEPTH_KINDS = ("relative", "metric")
# Relative disparities at or below this fraction of the largest count as "infinitely far".
MIN_DISPARITY_FRACTION = 1e-6
# The largest side the input frame is given to the model at (upstream returns depth at the
# frame's own size, interpolated from ~518 px; more is only memory).
DEPTH_ANYTHING_MAX_SIDE = 1024

# ------------------------------------------------------------------ the transformers path
TRANSFORMERS_INSTALL = 'pip install "vger_jax[depth-anything]" (transformers) plus torch'
DEPTH_ANYTHING_HUB_HOW_TO_GET = (
    "huggingface-cli download depth-anything/Depth-Anything-V2-Small-hf --local-dir DIR (relative; -Base-hf, "
    "-Large-hf), or depth-anything/Depth-Anything-V2-Metric-Indoor-Small-hf (metric, max_depth 20; -Outdoor-: 80)"
)
HUB_MODEL_TYPE = "depth_anything"
HUB_CONFIG = "config.json"
HUB_PREPROCESSOR_CONFIG = "preprocessor_config.json"
HUB_WEIGHT_FILES = "model.safetensors|model.safetensors.index.json"
# The preprocessor_config.json of the Depth-Anything-V2-*-hf repositories (DPTImageProcessor),
# used when a folder has none.
HUB_PREPROCESSING = {
    "size": (518, 518),  # (height, width)
    "keep_aspect_ratio": True,
    "ensure_multiple_of": 14,
    "resample": 3,  # PIL bicubic
    "rescale_factor": 1.0 / 255.0,
    "image_mean": (0.485, 0.456, 0.406),
    "image_std": (0.229, 0.224, 0.225),
}
# The DINOv2 backbones' widths, for naming the encoder in the source string.
HUB_ENCODERS = {384: "vits", 768: "vitb", 1024: "vitl", 1536: "vitg"}
CUBIC_A = -0.75  # PyTorch's bicubic coefficient (upsample_bicubic2d)


def read_hub_config(folder: str | os.PathLike) -> dict:
    """What a hub-format Depth Anything folder's config.json says, read as JSON (no
    transformers import): {"kind": "relative" | "metric", "max_depth": float | None,
    "encoder": "vits" | ... | None, "patch_size": int}. Raises ValueError naming the file
    for a config that is not a Depth Anything one."""
    path = Path(folder) / HUB_CONFIG
    try:
        config = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ValueError(f"{path}: cannot read it as JSON ({err})") from err
    if config.get("model_type") != HUB_MODEL_TYPE:
        raise ValueError(
            f"{path}: model_type is {config.get('model_type')!r}, not {HUB_MODEL_TYPE!r} "
            "(a DepthAnythingForDepthEstimation checkpoint)"
        )
    kind = config.get("depth_estimation_type") or "relative"
    if kind not in DEPTH_KINDS:
        raise ValueError(f"{path}: depth_estimation_type is {kind!r}, expected one of {DEPTH_KINDS}")
    max_depth = None
    if kind == "metric":
        max_depth = config.get("max_depth")
        if not isinstance(max_depth, (int, float)) or not max_depth > 0:
            raise ValueError(f"{path}: a metric model needs max_depth > 0 (20 indoor, 80 outdoor), got {max_depth!r}")
        max_depth = float(max_depth)
    backbone = config.get("backbone_config") or {}
    return {
        "kind": kind,
        "max_depth": max_depth,
        "encoder": HUB_ENCODERS.get(backbone.get("hidden_size")),  # pyright: ignore[reportArgumentType]  (get(None) gives None, as meant)
        "patch_size": int(config.get("patch_size", 14)),
    }


def read_hub_preprocessing(folder: str | os.PathLike) -> tuple[dict, str]:
    """(settings like ``HUB_PREPROCESSING``, where they came from) of a hub-format folder:
    its preprocessor_config.json, else the Depth-Anything-V2-*-hf defaults. Raises
    ValueError for settings this numpy preprocessing does not implement (padding, no resize,
    no rescale or normalisation)."""
    path = Path(folder) / HUB_PREPROCESSOR_CONFIG
    if not path.is_file():
        return dict(HUB_PREPROCESSING), f"no {HUB_PREPROCESSOR_CONFIG}: the Depth-Anything-V2-hf defaults"
    try:
        raw = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ValueError(f"{path}: cannot read it as JSON ({err})") from err
    unsupported = [
        k
        for k, bad in (("do_resize", False), ("do_rescale", False), ("do_normalize", False), ("do_pad", True))
        if raw.get(k, not bad) == bad
    ]
    if unsupported:
        raise ValueError(
            f"{path}: {', '.join(f'{k}={raw[k]}' for k in unsupported)} is not supported "
            "(vger_jax resizes, rescales and normalises as Depth-Anything-V2 does, without padding)"
        )
    size = raw.get("size", {})
    settings = {
        "size": (int(size.get("height", 518)), int(size.get("width", 518))),
        "keep_aspect_ratio": bool(raw.get("keep_aspect_ratio", True)),
        "ensure_multiple_of": int(raw.get("ensure_multiple_of", 14)),
        "resample": int(raw.get("resample", 3)),
        "rescale_factor": float(raw.get("rescale_factor", 1.0 / 255.0)),
        "image_mean": tuple(float(v) for v in raw.get("image_mean", HUB_PREPROCESSING["image_mean"])),
        "image_std": tuple(float(v) for v in raw.get("image_std", HUB_PREPROCESSING["image_std"])),
    }
    if len(settings["image_mean"]) != 3 or len(settings["image_std"]) != 3 or min(settings["image_std"]) <= 0:
        raise ValueError(f"{path}: image_mean and image_std need 3 values each (std > 0)")
    return settings, str(path.name)


def hub_input_shape(
    height: int, width: int, size: tuple[int, int] = (518, 518), keep_aspect_ratio: bool = True, multiple: int = 14
) -> tuple[int, int]:
    """(height, width) transformers' DPT preprocessing resizes an image of ``height`` x
    ``width`` to (``get_resize_output_image_size``): with ``keep_aspect_ratio``, the one scale
    of the two (to size's height or width) closer to 1, then each side rounded to a multiple
    of ``multiple`` (Python's round; down if that overshoots nothing, up if it reaches 0)."""

    def constrain(value: float) -> int:
        x = round(value / multiple) * multiple
        if x < 0:
            x = math.ceil(value / multiple) * multiple
        return int(x)

    scale_h, scale_w = size[0] / height, size[1] / width
    if keep_aspect_ratio:
        if abs(1 - scale_w) < abs(1 - scale_h):
            scale_h = scale_w
        else:
            scale_w = scale_h
    out = constrain(scale_h * height), constrain(scale_w * width)
    if min(out) < multiple:
        raise ValueError(
            f"a {width}x{height} px image resizes to {out[1]}x{out[0]} px, less than one "
            f"{multiple} px patch; crop it to a less elongated shape"
        )
    return out


def hub_preprocess(image: np.ndarray, settings: dict | None = None) -> np.ndarray:
    """The model input (1, 3, h, w) float32 for an (H, W, 3) uint8 RGB image, as transformers'
    ``DPTImageProcessor`` makes it: PIL resize (``settings["resample"]``, bicubic) of the uint8
    image to ``hub_input_shape``, times ``rescale_factor``, minus mean over std per channel."""
    settings = {**HUB_PREPROCESSING, **(settings or {})}
    from PIL import Image

    image = np.asarray(image)
    if image.ndim != 3 or image.shape[-1] != 3 or image.dtype != np.uint8:
        raise ValueError(f"expected an (H, W, 3) uint8 RGB image, got {image.shape} {image.dtype}")
    h, w = hub_input_shape(
        image.shape[0], image.shape[1], settings["size"], settings["keep_aspect_ratio"], settings["ensure_multiple_of"]
    )
    resized = np.asarray(Image.fromarray(image).resize((w, h), Image.Resampling(settings["resample"])), np.float64)
    mean, std = np.asarray(settings["image_mean"]), np.asarray(settings["image_std"])
    out = (resized * settings["rescale_factor"] - mean) / std
    return np.ascontiguousarray(out.transpose(2, 0, 1)[None], np.float32)


def _cubic_weights(t: np.ndarray, a: float = CUBIC_A) -> np.ndarray:
    """(..., 4) Keys cubic convolution weights for the samples at offsets -1, 0, 1, 2 of a
    point ``t`` in [0, 1) past the left neighbour (PyTorch's ``get_cubic_upsample_coefficients``)."""

    def near(x):  # |x| <= 1
        return ((a + 2) * x - (a + 3)) * x * x + 1

    def far(x):  # 1 < |x| < 2
        return ((a * x - 5 * a) * x + 8 * a) * x - 4 * a

    return np.stack([far(t + 1), near(t), near(1 - t), far(2 - t)], -1)


def _bicubic_matrix(n_in: int, n_out: int) -> np.ndarray:
    """(n_out, n_in) float64: PyTorch's 1-D bicubic interpolation, align_corners=False
    (source x = (i + 0.5) n_in / n_out - 0.5, not clamped; the taps are clamped to the edge)."""
    scale = n_in / n_out
    src = (np.arange(n_out) + 0.5) * scale - 0.5
    left = np.floor(src)
    weights = _cubic_weights(src - left)
    taps = np.clip(left[:, None].astype(np.int64) + np.arange(-1, 3), 0, n_in - 1)
    matrix = np.zeros((n_out, n_in))
    np.add.at(matrix, (np.repeat(np.arange(n_out), 4), taps.ravel()), weights.ravel())
    return matrix


def resize_prediction(prediction: np.ndarray, height: int, width: int) -> np.ndarray:
    """A predicted (h, w) map resized to (height, width) float64 as transformers'
    ``post_process_depth_estimation`` does (``torch.nn.functional.interpolate``, bicubic,
    align_corners=False); bicubic can overshoot, so a metric map may get values <= 0 near
    sharp edges (dropped later as invalid)."""
    prediction = np.asarray(prediction, np.float64)
    if prediction.ndim != 2:
        raise ValueError(f"the prediction must be (h, w), got {prediction.shape}")
    rows = _bicubic_matrix(prediction.shape[0], int(height))
    cols = _bicubic_matrix(prediction.shape[1], int(width))
    return rows @ prediction @ cols.T


def parse_checkpoint_name(path: str | os.PathLike) -> dict:
    """What a Depth Anything V2 checkpoint's file name says: {"kind": "relative" | "metric" |
    None, "encoder": "vitl" | ... | None, "max_depth": 20.0 | 80.0 | None}."""
    name = Path(path).name.lower()
    encoder = next((e for e in DEPTH_ANYTHING_CONFIGS if re.search(rf"(^|[_\-.]){e}([_\-.]|$)", name)), None)
    if "metric" in name:
        max_depth = next((v for k, v in METRIC_MAX_DEPTH.items() if k in name), None)
        return {"kind": "metric", "encoder": encoder, "max_depth": max_depth}
    if name.startswith("depth_anything_v2_"):
        return {"kind": "relative", "encoder": encoder, "max_depth": None}
    return {"kind": None, "encoder": encoder, "max_depth": None}


def relative_disparity_to_depth(
    disparity: np.ndarray, shift: float = 0.0, median_depth: float = 1.0
) -> tuple[np.ndarray, np.ndarray]:
    """Depth from an affine-invariant disparity d (true inverse depth = a d + b, a > 0):
    depth = 1 / (d + shift) with shift = b / a (0 when unknown), rescaled so the median over
    the valid pixels is ``median_depth``. Returns (depth, valid); invalid pixels (d + shift
    <= 1e-6 of the largest value, i.e. at infinity) have depth 0."""
    d = np.asarray(disparity, np.float64) + float(shift)
    if not np.all(np.isfinite(d)):
        raise ValueError("the disparity map has non-finite values")
    top = d.max()
    if top <= 0:
        raise ValueError(
            f"every pixel's disparity + shift is <= 0 (max {top:g}): no finite depth; check disparity_shift={shift:g}"
        )
    valid = d > MIN_DISPARITY_FRACTION * top
    depth = np.zeros_like(d)
    depth[valid] = 1.0 / d[valid]
    depth *= float(median_depth) / np.median(depth[valid])
    return depth, valid


def resolve_intrinsics(
    width: int,
    height: int,
    K: np.ndarray | None = None,
    fov_deg: float | None = None,
    video_cameras: Cameras | None = None,
) -> tuple[np.ndarray, str]:
    """(3, 3) pixel intrinsics for an input frame of ``width`` x ``height`` and where they came
    from: ``K`` if given, else ``fov_deg``, else the video's camera 0, else Seva's default FOV."""
    if K is not None:
        K = np.asarray(K, np.float64)
        if K.shape != (3, 3):
            raise ValueError(f"K must be (3, 3), got {K.shape}")
        return K, "given intrinsics"
    if fov_deg is not None:
        return intrinsics_from_fov(
            float(fov_deg), width, height
        ), f"assumed centred pinhole, FOV {float(fov_deg):g} deg"
    if video_cameras is not None:
        if (video_cameras.width, video_cameras.height) != (width, height):
            raise ValueError(
                f"the video's cameras are {video_cameras.width}x{video_cameras.height} but its frames {width}x{height}"
            )
        return np.array(video_cameras.K[0]), "the video's camera of frame 0"
    return (
        intrinsics_from_fov(DEFAULT_FOV_DEG, width, height),
        f"assumed centred pinhole, FOV {DEFAULT_FOV_DEG:g} deg (Seva's default)",
    )


def depth_anything_to_reconstruction(
    prediction: np.ndarray,
    image: np.ndarray,
    K: np.ndarray,
    *,
    kind: str,
    disparity_shift: float = 0.0,
    median_depth: float = 1.0,
    source: str,
) -> Reconstruction:
    """One Depth Anything V2 prediction (H, W) -> ``Reconstruction`` in the input camera's
    frame. ``kind`` "relative": ``prediction`` is affine-invariant disparity (see
    ``relative_disparity_to_depth``); "metric": z-depth in metres, pixels <= 0 dropped.
    Confidence kind "none"."""
    prediction = np.asarray(prediction, np.float64)
    image = np.asarray(image)
    if prediction.ndim != 2 or image.shape != prediction.shape + (3,):
        raise ValueError(f"prediction (H, W) and image (H, W, 3) must match, got {prediction.shape}, {image.shape}")
    H, W = prediction.shape
    if kind == "relative":
        depth, valid = relative_disparity_to_depth(prediction, disparity_shift, median_depth)
        how = f"relative disparity, shift {disparity_shift:g}, median depth {median_depth:g} (arbitrary units)"
    elif kind == "metric":
        depth = prediction
        valid = np.isfinite(depth) & (depth > 0)
        how = "metric depth (m)"
    else:
        raise ValueError(f"kind must be one of {DEPTH_KINDS}, got {kind!r}")
    cameras = Cameras(K=np.asarray(K, np.float64)[None], c2w=np.eye(4)[None], width=W, height=H)
    points = unproject_depth(depth[None], cameras.K, cameras.c2w)
    return maps_to_reconstruction(
        points,
        image[None],
        None,
        valid[None],
        confidence_kind=CONFIDENCE_KIND_NONE,
        cameras=cameras,
        source=f"{source}, {how}",
        who="Depth Anything V2",
    )


def _prefer_package_folder(folder: Path) -> None:
    """Makes ``import depth_anything_v2.dpt`` resolve to ``folder/depth_anything_v2/dpt.py``.
    The relative and the metric variant share the (namespace) package name, so a variant
    imported earlier from elsewhere is dropped from sys.modules (models already built keep
    working) and ``folder`` goes first on sys.path."""
    folder = folder.resolve()
    cached = sys.modules.get("depth_anything_v2.dpt")
    wanted = folder / "depth_anything_v2" / "dpt.py"
    if cached is not None and Path(getattr(cached, "__file__", "") or "").resolve() != wanted:
        for name in [n for n in sys.modules if n == "depth_anything_v2" or n.startswith("depth_anything_v2.")]:
            del sys.modules[name]
    key = str(folder)
    while key in sys.path:
        sys.path.remove(key)
    sys.path.insert(0, key)


class DepthAnythingV2Reconstructor:
    """``Reconstructor`` of the input frame (frame 0) by Depth Anything V2.

    Args:
      weights: the upstream .pth checkpoint, or a hub-format folder (config.json +
        model.safetensors) for the transformers path; None reads $VGER_DEPTH_ANYTHING_WEIGHTS.
      device: torch device.
      kind: "relative" or "metric"; None reads it from the file name (and refuses a name
        that says neither) or from the folder's config.json.
      encoder: "vits" / "vitb" / "vitl" / "vitg"; None reads it from the file name (a
        folder's config.json fixes the architecture; a given encoder must agree with it).
      max_depth: metric models' range in metres; None reads it from the name (20 Hypersim,
        80 VKITTI) or from config.json (which a given value must match).
      input_size: the model's working size (518, as upstream; the upstream path only: a
        folder's preprocessor_config.json sets it for the transformers path).
      K, fov_deg: intrinsics of the input frame (see ``resolve_intrinsics``).
      disparity_shift, median_depth: relative models only, see ``relative_disparity_to_depth``.
      repo: the Depth-Anything-V2 clone; None reads $VGER_DEPTH_ANYTHING_REPO, else
        ``depth_anything_v2`` must be importable already (and be the right kind). Not used
        by the transformers path.

    ``backend`` is "depth_anything_v2" (the clone) or "transformers" (a hub-format folder).
    """

    def __init__(
        self,
        weights: str | os.PathLike | None = None,
        device: str = "cuda",
        *,
        kind: str | None = None,
        encoder: str | None = None,
        max_depth: float | None = None,
        input_size: int = 518,
        K: np.ndarray | None = None,
        fov_deg: float | None = None,
        disparity_shift: float = 0.0,
        median_depth: float = 1.0,
        repo: str | os.PathLike | None = None,
    ):
        self.weights = resolve_weights(
            weights,
            ENV_DEPTH_ANYTHING_WEIGHTS,
            what="Depth Anything V2 weights",
            option="--weights depth-anything=PATH (vger run) or weights=PATH",
            how_to_get=f"{DEPTH_ANYTHING_HOW_TO_GET}; or a hub-format folder: {DEPTH_ANYTHING_HUB_HOW_TO_GET}",
            kind="file-or-dir",
            required=(HUB_CONFIG, HUB_WEIGHT_FILES),
        )
        self.backend = "transformers" if self.weights.is_dir() else "depth_anything_v2"
        self.preprocessing, self.preprocessing_source = None, None
        if self.backend == "transformers":
            kind, encoder, max_depth = self._from_hub_config(kind, encoder, max_depth)
            self.preprocessing, self.preprocessing_source = read_hub_preprocessing(self.weights)
        else:
            kind, encoder, max_depth = self._from_file_name(kind, encoder, max_depth)
        if not median_depth > 0:
            raise ValueError(f"median_depth must be positive, got {median_depth}")
        self.device = str(device)
        self.kind = kind
        self.encoder = encoder
        self.max_depth = None if max_depth is None else float(max_depth)
        self.input_size = int(input_size)
        self.K = None if K is None else np.asarray(K, np.float64)
        self.fov_deg = fov_deg
        self.disparity_shift = float(disparity_shift)
        self.median_depth = float(median_depth)
        self.repo = repo if repo is not None else (os.environ.get(ENV_DEPTH_ANYTHING_REPO) or None)
        self._loaded = None

    def _from_file_name(self, kind, encoder, max_depth):
        named = parse_checkpoint_name(self.weights)
        kind = kind or named["kind"]
        if kind not in DEPTH_KINDS:
            raise ValueError(
                f"cannot tell from the name {self.weights.name!r} whether it is a relative or a metric "
                "Depth Anything V2 model; pass kind='relative' or kind='metric'"
            )
        if named["kind"] is not None and named["kind"] != kind:
            raise ValueError(f"{self.weights.name!r} is a {named['kind']} checkpoint by its name, but kind={kind!r}")
        encoder = encoder or named["encoder"]
        if encoder not in DEPTH_ANYTHING_CONFIGS:
            raise ValueError(
                f"cannot tell the encoder of {self.weights.name!r}; pass encoder= one of {sorted(DEPTH_ANYTHING_CONFIGS)}"
            )
        if kind == "metric":
            max_depth = max_depth if max_depth is not None else named["max_depth"]
            if max_depth is None or not max_depth > 0:
                raise ValueError(
                    f"a metric model needs max_depth (20 for Hypersim/indoor, 80 for VKITTI/outdoor); "
                    f"{self.weights.name!r} does not say which"
                )
        elif max_depth is not None:
            raise ValueError("max_depth applies to metric models only")
        return kind, encoder, max_depth

    def _from_hub_config(self, kind, encoder, max_depth):
        config = read_hub_config(self.weights)
        where = self.weights / HUB_CONFIG
        if kind is not None and kind != config["kind"]:
            raise ValueError(f"{where} is a {config['kind']} model (depth_estimation_type), but kind={kind!r}")
        if encoder is not None and config["encoder"] is not None and encoder != config["encoder"]:
            raise ValueError(f"{where} has a {config['encoder']} backbone, but encoder={encoder!r}")
        if max_depth is not None:
            if config["kind"] != "metric":
                raise ValueError("max_depth applies to metric models only")
            if float(max_depth) != config["max_depth"]:
                raise ValueError(
                    f"{where} has max_depth {config['max_depth']:g} (its head's range), but max_depth={max_depth}"
                )
        return config["kind"], config["encoder"] or "custom", config["max_depth"]

    @classmethod
    def from_settings(cls, weights: str | None = None, device: str = "cuda", **options) -> DepthAnythingV2Reconstructor:
        return cls(weights=weights, device=device, **options)

    def load(self) -> types.SimpleNamespace:
        """Imports torch and the right ``depth_anything_v2`` (or transformers) and loads the
        checkpoint (once)."""
        if self._loaded is not None:
            return self._loaded
        if self.backend == "transformers":
            self._loaded = self._load_hub()
            return self._loaded
        torch = import_torch()
        folder = None
        if self.repo is not None:
            folder = Path(self.repo).expanduser() / ("metric_depth" if self.kind == "metric" else "")
            _prefer_package_folder(folder)
        dpt = import_module("depth_anything_v2.dpt", install=DEPTH_ANYTHING_INSTALL, repo=folder)
        is_metric = "max_depth" in inspect.signature(dpt.DepthAnythingV2.__init__).parameters
        if is_metric != (self.kind == "metric"):
            raise MissingPackageError(
                f"the importable depth_anything_v2 ({Path(dpt.__file__).parent}) is the "  # pyright: ignore[reportArgumentType]  (a package module has a __file__)
                f"{'metric' if is_metric else 'relative'} one but the checkpoint is {self.kind}; pass "
                f"repo=<clone> (the adapter then imports from <clone>{'/metric_depth' if self.kind == 'metric' else ''})"
            )
        config = dict(DEPTH_ANYTHING_CONFIGS[self.encoder])  # pyright: ignore[reportArgumentType]  (__init__ resolved the encoder from the file name or hub config)
        if self.kind == "metric":
            config["max_depth"] = self.max_depth
        with torch.device(self.device):
            model = dpt.DepthAnythingV2(**config)
        model.load_state_dict(torch.load(str(self.weights), map_location="cpu", mmap=True))
        model = model.to(self.device).eval()
        self._loaded = types.SimpleNamespace(torch=torch, model=model)
        return self._loaded

    def _load_hub(self) -> types.SimpleNamespace:
        use_local_files_only()
        torch = import_torch()
        transformers = import_module("transformers", install=TRANSFORMERS_INSTALL)
        if not hasattr(transformers, "DepthAnythingForDepthEstimation"):
            raise MissingPackageError(
                f"transformers {transformers.__version__} has no DepthAnythingForDepthEstimation; "
                f"{TRANSFORMERS_INSTALL} (4.45 or later)"
            )
        model = transformers.DepthAnythingForDepthEstimation.from_pretrained(str(self.weights), local_files_only=True)
        head = model.config.depth_estimation_type or "relative"
        if head != self.kind:  # config.json was read above; the loaded model must agree
            raise ValueError(f"{self.weights}: transformers built a {head} head, config.json says {self.kind}")
        model = model.to(self.device).eval()
        return types.SimpleNamespace(torch=torch, model=model)

    def predict(self, image: np.ndarray) -> np.ndarray:
        """The raw (H, W) float32 prediction for an (H, W, 3) uint8 RGB image: disparity
        (relative) or metres (metric)."""
        loaded = self.load()
        torch, model = loaded.torch, loaded.model
        if self.backend == "transformers":
            pixels = torch.from_numpy(hub_preprocess(image, self.preprocessing)).to(self.device)
            with torch.no_grad():
                out = model(pixel_values=pixels).predicted_depth[0]
            h, w = np.asarray(image).shape[:2]
            return resize_prediction(out.float().cpu().numpy(), h, w).astype(np.float32)
        bgr = np.ascontiguousarray(np.asarray(image)[..., ::-1])
        with torch.no_grad():
            tensor, (h, w) = model.image2tensor(bgr, self.input_size)
            out = model(tensor.to(self.device))
            out = torch.nn.functional.interpolate(out[:, None], (h, w), mode="bilinear", align_corners=True)[0, 0]
        return out.float().cpu().numpy()

    def reconstruct(self, video: Video) -> Reconstruction:
        image = np.asarray(video.frames[0])
        h, w = image.shape[:2]
        K, origin = resolve_intrinsics(w, h, self.K, self.fov_deg, video.cameras)
        image, (sx, sy) = fit_side_limits(image, "DepthAnythingV2Reconstructor", max_side=DEPTH_ANYTHING_MAX_SIDE)
        K = scale_intrinsics(K, sx, sy)
        prediction = self.predict(image)
        what = f"{self.kind}{'' if self.max_depth is None else f' (max {self.max_depth:g} m)'}"
        via = " via transformers" if self.backend == "transformers" else ""
        source = f"depth anything v2{via} {self.encoder} {what} {self.weights.name}, input frame only, {origin}"
        return depth_anything_to_reconstruction(
            prediction,
            image,
            K,
            kind=self.kind,
            disparity_shift=self.disparity_shift,
            median_depth=self.median_depth,
            source=source,
        )
