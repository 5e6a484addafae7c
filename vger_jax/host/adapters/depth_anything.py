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
"""

from __future__ import annotations

import inspect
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
        return intrinsics_from_fov(float(fov_deg), width, height), f"assumed centred pinhole, FOV {float(fov_deg):g} deg"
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
        points, image[None], None, valid[None], confidence_kind=CONFIDENCE_KIND_NONE, cameras=cameras,
        source=f"{source}, {how}", who="Depth Anything V2",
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
      weights: the .pth checkpoint; None reads $VGER_DEPTH_ANYTHING_WEIGHTS.
      device: torch device.
      kind: "relative" or "metric"; None reads it from the file name (and refuses a name
        that says neither).
      encoder: "vits" / "vitb" / "vitl" / "vitg"; None reads it from the file name.
      max_depth: metric models' range in metres; None reads it from the name (20 Hypersim,
        80 VKITTI).
      input_size: the model's working size (518, as upstream).
      K, fov_deg: intrinsics of the input frame (see ``resolve_intrinsics``).
      disparity_shift, median_depth: relative models only, see ``relative_disparity_to_depth``.
      repo: the Depth-Anything-V2 clone; None reads $VGER_DEPTH_ANYTHING_REPO, else
        ``depth_anything_v2`` must be importable already (and be the right kind).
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
            weights, ENV_DEPTH_ANYTHING_WEIGHTS, what="Depth Anything V2 weights",
            option="--weights depth-anything=PATH (vger run) or weights=PATH", how_to_get=DEPTH_ANYTHING_HOW_TO_GET, kind="file",
        )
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

    @classmethod
    def from_settings(cls, weights: str | None = None, device: str = "cuda", **options) -> "DepthAnythingV2Reconstructor":
        return cls(weights=weights, device=device, **options)

    def load(self) -> types.SimpleNamespace:
        """Imports torch and the right ``depth_anything_v2`` and loads the checkpoint (once)."""
        if self._loaded is not None:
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
                f"the importable depth_anything_v2 ({Path(dpt.__file__).parent}) is the "
                f"{'metric' if is_metric else 'relative'} one but the checkpoint is {self.kind}; pass "
                f"repo=<clone> (the adapter then imports from <clone>{'/metric_depth' if self.kind == 'metric' else ''})"
            )
        config = dict(DEPTH_ANYTHING_CONFIGS[self.encoder])
        if self.kind == "metric":
            config["max_depth"] = self.max_depth
        with torch.device(self.device):
            model = dpt.DepthAnythingV2(**config)
        model.load_state_dict(torch.load(str(self.weights), map_location="cpu", mmap=True))
        model = model.to(self.device).eval()
        self._loaded = types.SimpleNamespace(torch=torch, model=model)
        return self._loaded

    def predict(self, image: np.ndarray) -> np.ndarray:
        """The raw (H, W) float32 prediction for an (H, W, 3) uint8 RGB image: disparity
        (relative) or metres (metric)."""
        loaded = self.load()
        torch, model = loaded.torch, loaded.model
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
        source = f"depth anything v2 {self.encoder} {what} {self.weights.name}, input frame only, {origin}"
        return depth_anything_to_reconstruction(
            prediction, image, K, kind=self.kind, disparity_shift=self.disparity_shift,
            median_depth=self.median_depth, source=source,
        )
