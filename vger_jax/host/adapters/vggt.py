"""VGGT (facebookresearch/vggt) as a ``Reconstructor``: one feed-forward pass over any
number of frames (one included).

The model-calling half follows the repository's README and ``demo_viser.py``:
``load_and_preprocess_images(paths)`` ((S, 3, H, W) in [0, 1], width 518, height a multiple
of 14, centre-cropped to at most 518), ``model(images)`` under bf16 autocast (fp16 before
compute capability 8), ``pose_encoding_to_extri_intri(pose_enc, (H, W))``
(``vggt/utils/pose_enc.py``: OpenCV world-to-camera extrinsics (S, 3, 4) and pixel intrinsics
(S, 3, 3) with the principal point at (W/2, H/2)). Points come from the depth head unprojected
with those cameras (``unproject_depth_map_to_point_map`` in ``vggt/utils/geometry.py``, which
the demo prefers to the point head), with ``depth_conf`` as confidence; ``use_point_map=True``
takes ``world_points`` / ``world_points_conf`` instead. Both confidences are "expp1",
1 + exp(x) >= 1; the demo keeps points above a percentile (50 by default), which is the
default filter of kind "vggt".

VGGT's pixel grid has integer centres (``depth_to_cam_coords_points`` uses ``arange(W)``), so
the intrinsics move by +0.5 px into the interface's convention; the unprojection here is then
the same as upstream's.

Split: ``vggt_cameras`` and ``vggt_to_reconstruction`` are pure numpy; ``VGGTReconstructor``
imports torch and vggt lazily.
"""

from __future__ import annotations

import os
import tempfile
import types
from pathlib import Path

import numpy as np

from vger_jax.host.adapters._common import (
    ENV_VGGT_WEIGHTS,
    float_images_to_uint8,
    import_module,
    import_torch,
    intrinsics_from_integer_pixel_centres,
    maps_to_reconstruction,
    prepare_frames,
    resolve_weights,
    rigid_inverse,
    unproject_depth,
    use_local_files_only,
    write_png_frames,
)
from vger_jax.host.interface import CONFIDENCE_KIND_VGGT, Cameras, Reconstruction, Video

VGGT_INSTALL = "git clone https://github.com/facebookresearch/vggt && pip install -e vggt; or pass repo=<clone>"
VGGT_HOW_TO_GET = (
    "`huggingface-cli download facebook/VGGT-1B model.pt --local-dir DIR` (non-commercial licence) or the "
    "VGGT-1B-Commercial checkpoint (https://huggingface.co/facebook/VGGT-1B-Commercial, after its form); "
    "a folder with config.json + model.safetensors (VGGT.from_pretrained) works too"
)
# upstream depth_to_world_coords_points keeps depth > eps = 1e-8
VGGT_MIN_DEPTH = 1e-8


def vggt_cameras(extrinsic: np.ndarray, intrinsic: np.ndarray, width: int, height: int) -> Cameras:
    """VGGT's OpenCV world-to-camera extrinsics (S, 3, 4) and integer-centred pixel intrinsics
    (S, 3, 3) -> ``Cameras`` (camera-to-world, interface-convention K).

    Raises ValueError for a non-finite or non-positive focal length (the camera head's FOV,
    passed through a ReLU, can be 0).
    """
    extrinsic = np.asarray(extrinsic, np.float64)
    intrinsic = np.asarray(intrinsic, np.float64)
    if extrinsic.ndim != 3 or extrinsic.shape[1:] != (3, 4):
        raise ValueError(f"VGGT extrinsics must be (S, 3, 4), got {extrinsic.shape}")
    if intrinsic.shape != (len(extrinsic), 3, 3):
        raise ValueError(f"VGGT intrinsics must be {(len(extrinsic), 3, 3)}, got {intrinsic.shape}")
    focal = intrinsic[:, [0, 1], [0, 1]]
    bad = ~np.all(np.isfinite(focal) & (focal > 0), axis=1) | ~np.all(np.isfinite(extrinsic), axis=(1, 2))
    if bad.any():
        raise ValueError(
            f"VGGT predicted a degenerate camera for frame(s) {np.flatnonzero(bad).tolist()} "
            f"(focal lengths {focal[bad].tolist()}): non-positive or infinite focal length, or non-finite pose"
        )
    return Cameras(
        K=intrinsics_from_integer_pixel_centres(intrinsic),
        c2w=rigid_inverse(extrinsic),
        width=int(width),
        height=int(height),
    )


def vggt_to_reconstruction(
    extrinsic: np.ndarray,
    intrinsic: np.ndarray,
    depth: np.ndarray,
    depth_conf: np.ndarray,
    colors: np.ndarray,
    *,
    world_points: np.ndarray | None = None,
    world_points_conf: np.ndarray | None = None,
    use_point_map: bool = False,
    source: str,
) -> Reconstruction:
    """VGGT's outputs (batch dimension removed, as the demo does with ``squeeze(0)``) ->
    ``Reconstruction``.

    Args:
      extrinsic: (S, 3, 4) world-to-camera. intrinsic: (S, 3, 3) pixel K (integer-centred).
      depth: (S, H, W, 1) or (S, H, W) z-depth. depth_conf: (S, H, W) >= 1.
      colors: (S, H, W, 3) uint8, the preprocessed frames.
      world_points, world_points_conf: the point head, (S, H, W, 3) and (S, H, W); used
        when ``use_point_map``.
    Points: depth unprojected with the predicted cameras (pixels with depth <= 1e-8 dropped,
    as upstream), or the point map. Confidence kind "vggt".
    """
    depth = np.asarray(depth, np.float64)
    if depth.ndim == 4 and depth.shape[-1] == 1:
        depth = depth[..., 0]
    if depth.ndim != 3:
        raise ValueError(f"VGGT depth must be (S, H, W, 1) or (S, H, W), got {depth.shape}")
    S, H, W = depth.shape
    cameras = vggt_cameras(extrinsic, intrinsic, W, H)
    if len(cameras) != S:
        raise ValueError(f"{len(cameras)} VGGT cameras for {S} depth maps")
    colors = np.asarray(colors)
    if colors.shape != (S, H, W, 3):
        raise ValueError(f"VGGT colours must be {(S, H, W, 3)}, got {colors.shape}")
    if use_point_map:
        if world_points is None or world_points_conf is None:
            raise ValueError("use_point_map needs world_points and world_points_conf")
        points = np.asarray(world_points, np.float64)
        conf = np.asarray(world_points_conf, np.float64)
        if points.shape != (S, H, W, 3) or conf.shape != (S, H, W):
            raise ValueError(
                f"VGGT point map must be {(S, H, W, 3)} with conf {(S, H, W)}, got {points.shape}, {conf.shape}"
            )
        valid = np.ones((S, H, W), bool)
        head = "point head"
    else:
        conf = np.asarray(depth_conf, np.float64)
        if conf.shape != (S, H, W):
            raise ValueError(f"VGGT depth_conf must be {(S, H, W)}, got {conf.shape}")
        points = unproject_depth(depth, cameras.K, cameras.c2w)
        valid = depth > VGGT_MIN_DEPTH
        head = "depth head + cameras"
    return maps_to_reconstruction(
        points,
        colors,
        conf,
        valid,
        confidence_kind=CONFIDENCE_KIND_VGGT,
        cameras=cameras,
        source=f"{source} ({head})",
        who="VGGT",
    )


class VGGTReconstructor:
    """``Reconstructor`` backed by VGGT.

    Args:
      weights: ``model.pt`` (a state dict, as on huggingface.co/facebook/VGGT-1B) or a folder
        for ``VGGT.from_pretrained`` (config.json + model.safetensors); None reads
        $VGER_VGGT_WEIGHTS.
      device: torch device.
      dtype: autocast dtype, "bfloat16" / "float16" / "float32"; None picks bf16 on compute
        capability >= 8 and fp16 below, as VGGT's README does (float32 on a CPU).
      preprocess_mode: ``load_and_preprocess_images`` mode, "crop" or "pad".
      use_point_map: take the point head instead of depth + cameras.
      repo: a vggt clone to import from, if the package is not installed.
    """

    def __init__(
        self,
        weights: str | os.PathLike | None = None,
        device: str = "cuda",
        *,
        dtype: str | None = None,
        preprocess_mode: str = "crop",
        use_point_map: bool = False,
        repo: str | os.PathLike | None = None,
    ):
        self.weights = resolve_weights(
            weights,
            ENV_VGGT_WEIGHTS,
            what="VGGT weights",
            option="--weights vggt=PATH (vger run) or weights=PATH",
            how_to_get=VGGT_HOW_TO_GET,
            kind="file-or-dir",
            required=("config.json", "model.safetensors|pytorch_model.bin"),
        )
        if dtype not in (None, "bfloat16", "float16", "float32"):
            raise ValueError(f"dtype must be bfloat16, float16, float32 or None, got {dtype!r}")
        if preprocess_mode not in ("crop", "pad"):
            raise ValueError(f"preprocess_mode must be 'crop' or 'pad', got {preprocess_mode!r}")
        self.device = str(device)
        self.dtype = dtype
        self.preprocess_mode = preprocess_mode
        self.use_point_map = bool(use_point_map)
        self.repo = repo
        self._loaded = None

    @classmethod
    def from_settings(cls, weights: str | None = None, device: str = "cuda", **options) -> VGGTReconstructor:
        return cls(weights=weights, device=device, **options)

    def load(self) -> types.SimpleNamespace:
        """Imports torch and vggt and loads the model (once)."""
        if self._loaded is not None:
            return self._loaded
        torch = import_torch()
        use_local_files_only()
        names = {"model": "vggt.models.vggt", "load_fn": "vggt.utils.load_fn", "pose_enc": "vggt.utils.pose_enc"}
        m = types.SimpleNamespace(
            **{k: import_module(v, install=VGGT_INSTALL, repo=self.repo) for k, v in names.items()}
        )
        if self.weights.is_dir():
            model = m.model.VGGT.from_pretrained(str(self.weights))
        else:
            with torch.device(self.device):  # build in place: a 1.3 B-parameter init on a CPU is slow
                model = m.model.VGGT()
            model.load_state_dict(torch.load(str(self.weights), map_location="cpu", mmap=True))
        model = model.to(self.device).eval()
        if self.dtype is not None:
            dtype = getattr(torch, self.dtype)
        elif self.device.startswith("cuda") and torch.cuda.is_available():
            major = torch.cuda.get_device_capability(torch.device(self.device))[0]
            dtype = torch.bfloat16 if major >= 8 else torch.float16
        else:
            dtype = torch.float32
        self._loaded = types.SimpleNamespace(torch=torch, m=m, model=model, dtype=dtype)
        return self._loaded

    def reconstruct(self, video: Video) -> Reconstruction:
        frames, _ = prepare_frames(video.frames, "VGGTReconstructor")
        loaded = self.load()
        torch, m, model = loaded.torch, loaded.m, loaded.model
        with tempfile.TemporaryDirectory(prefix="vger-vggt-") as tmp:
            paths = write_png_frames(frames, tmp)
            images = m.load_fn.load_and_preprocess_images(paths, mode=self.preprocess_mode).to(self.device)
        device_type = torch.device(self.device).type
        with (
            torch.no_grad(),
            torch.autocast(device_type=device_type, dtype=loaded.dtype, enabled=loaded.dtype != torch.float32),
        ):
            preds = model(images)
        extrinsic, intrinsic = m.pose_enc.pose_encoding_to_extri_intri(preds["pose_enc"], images.shape[-2:])

        def host(t):
            return t.detach().float().cpu().numpy().squeeze(0)

        source = f"vggt {Path(self.weights).name}, {len(frames)} frame{'s' if len(frames) > 1 else ''}"
        return vggt_to_reconstruction(
            host(extrinsic),
            host(intrinsic),
            host(preds["depth"]),
            host(preds["depth_conf"]),
            float_images_to_uint8(images.detach().float().cpu().numpy(), (0.0, 1.0)),
            world_points=host(preds["world_points"]),
            world_points_conf=host(preds["world_points_conf"]),
            use_point_map=self.use_point_map,
            source=source,
        )
