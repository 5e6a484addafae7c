"""DUSt3R (naver/dust3r) as a ``Reconstructor``.

The model-calling half follows the repository's README and ``dust3r/demo.py``
(``get_reconstructed_scene``): ``load_images`` (long side 512, centre crop to multiples of
16), ``make_pairs(scene_graph="complete", symmetrize=True)``, ``inference``, then
``global_aligner`` with ``PointCloudOptimizer`` and ``compute_global_alignment(init="mst",
niter=300, schedule="cosine", lr=0.01)`` for three or more frames, or ``PairViewer`` (no
optimisation) for two. One frame is duplicated into a pair, as the demo does, and only the
first copy is kept.

Outputs read back (``dust3r/cloud_opt/base_opt.py``, ``optimizer.py``, ``pair_viewer.py``):
``get_pts3d()`` per view (H, W, 3) in the aligned world frame, ``im_conf`` per view (H, W),
DUSt3R's confidence 1 + exp(x) >= 1 (``heads/postprocess.py``, conf_mode ('exp', 1, inf));
``get_masks()`` is ``im_conf > min_conf_thr`` (3 by default) and ``get_conf()`` returns
log(conf), so the raw ``im_conf`` is what is kept. ``get_im_poses()`` camera-to-world (OpenCV),
``get_intrinsics()`` pixel K with the principal point at (W/2, H/2) in DUSt3R's
integer-centred pixel grid (``xy_grid``).

Split: ``dust3r_to_reconstruction`` is pure numpy; ``Dust3rReconstructor`` imports torch
and dust3r lazily.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import os
import tempfile
import types
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from vger_jax.host.adapters._common import (
    ENV_DUST3R_REPO,
    ENV_DUST3R_WEIGHTS,
    float_images_to_uint8,
    import_module,
    import_torch,
    intrinsics_from_integer_pixel_centres,
    maps_to_reconstruction,
    prepare_frames,
    resolve_weights,
    use_local_files_only,
    write_png_frames,
)
from vger_jax.host.interface import CONFIDENCE_KIND_DUST3R, Cameras, Reconstruction, Video

DUST3R_INSTALL = (
    "git clone --recursive https://github.com/naver/dust3r && pip install -r dust3r/requirements.txt, "
    f"then pass repo=<clone> or set {ENV_DUST3R_REPO}=<clone> (dust3r has no pip package; the croco "
    "submodule must be checked out)"
)
DUST3R_HOW_TO_GET = (
    "`wget https://download.europe.naverlabs.com/ComputerVision/DUSt3R/DUSt3R_ViTLarge_BaseDecoder_512_dpt.pth` "
    "(a .pth file), or `huggingface-cli download naver/DUSt3R_ViTLarge_BaseDecoder_512_dpt --local-dir DIR` "
    "(a folder with config.json and model.safetensors)"
)
# DUSt3R's confidences are 1 + exp(x); float32 arithmetic cannot take them below 1.
DUST3R_CONF_FLOOR = 1.0


def dust3r_to_reconstruction(
    pts3d: Sequence[np.ndarray] | np.ndarray,
    conf: Sequence[np.ndarray] | np.ndarray,
    c2w: np.ndarray,
    K: np.ndarray,
    colors: np.ndarray,
    *,
    n_frames: int,
    source: str,
) -> Reconstruction:
    """DUSt3R's per-view outputs -> ``Reconstruction``.

    Args:
      pts3d: V arrays (H, W, 3), world points of each view (``scene.get_pts3d()``).
      conf: V arrays (H, W), DUSt3R confidence >= 1 (``scene.im_conf``).
      c2w: (V, 4, 4) camera-to-world (``scene.get_im_poses()``).
      K: (V, 3, 3) pixel intrinsics in DUSt3R's integer-centred convention
        (``scene.get_intrinsics()``).
      colors: (V, H, W, 3) uint8, the images DUSt3R saw.
      n_frames: frames given to the reconstructor; views beyond it (the duplicate of a
        single frame) are dropped.
    Confidence kind "dust3r"; cameras in the interface's convention (principal point + 0.5).
    """
    pts3d = np.asarray(pts3d, np.float64)
    conf = np.asarray(conf, np.float64)
    c2w = np.asarray(c2w, np.float64)
    K = np.asarray(K, np.float64)
    colors = np.asarray(colors)
    if pts3d.ndim != 4 or pts3d.shape[-1] != 3:
        raise ValueError(f"DUSt3R pts3d must be (V, H, W, 3), got {pts3d.shape}")
    V, H, W = pts3d.shape[:3]
    if conf.shape != (V, H, W):
        raise ValueError(f"DUSt3R conf must be {(V, H, W)}, got {conf.shape}")
    if c2w.shape != (V, 4, 4) or K.shape != (V, 3, 3) or colors.shape != (V, H, W, 3):
        raise ValueError(
            f"DUSt3R poses/intrinsics/colours must be {(V, 4, 4)}, {(V, 3, 3)}, {(V, H, W, 3)}; "
            f"got {c2w.shape}, {K.shape}, {colors.shape}"
        )
    finite = np.isfinite(conf)
    if finite.any() and conf[finite].min() < DUST3R_CONF_FLOOR:
        raise ValueError(
            f"confidences down to {conf[finite].min():.3g} are not DUSt3R's (1 + exp(x) >= 1): pass scene.im_conf, "
            "not scene.get_conf() (which is log(conf))"
        )
    if not 1 <= n_frames <= V:
        raise ValueError(f"n_frames must be in [1, {V}], got {n_frames}")
    v = slice(0, n_frames)
    focal = K[v][:, [0, 1], [0, 1]]
    bad = ~(np.all(np.isfinite(focal) & (focal > 0), axis=1) & np.all(np.isfinite(c2w[v]), axis=(1, 2)))
    if bad.any():
        raise ValueError(
            f"DUSt3R's alignment returned degenerate cameras for view(s) {np.flatnonzero(bad).tolist()} "
            f"(focal lengths {focal[bad].tolist()}): the pairwise predictions gave no usable focal length "
            "(estimate_focal_knowing_depth); check the frames, or try another scene_graph or more frames"
        )
    cameras = Cameras(K=intrinsics_from_integer_pixel_centres(K[v]), c2w=c2w[v], width=W, height=H)
    return maps_to_reconstruction(
        pts3d[v],
        colors[v],
        conf[v],
        np.ones((n_frames, H, W), bool),
        confidence_kind=CONFIDENCE_KIND_DUST3R,
        cameras=cameras,
        source=source,
        who="DUSt3R",
    )


class Dust3rReconstructor:
    """``Reconstructor`` backed by DUSt3R with global alignment.

    Args:
      weights: a DUSt3R checkpoint (.pth, as naver distributes it) or a Hugging Face folder
        (config.json + model.safetensors); None reads $VGER_DUST3R_WEIGHTS.
      device: torch device ("cuda", "cpu"; the global alignment is slow on a CPU).
      image_size: ``load_images`` size (512 for the 512 models, 224 for the 224 ones).
      scene_graph: ``make_pairs`` graph ("complete", "swin-3", "oneref-0", ...).
      niter, schedule, lr: ``compute_global_alignment`` settings.
      batch_size: pairs per ``inference`` batch.
      square_ok: keep square frames square; None follows the demo (the model's
        ``square_ok`` attribute, absent = False, so 576x576 frames are cropped to 512x384).
      repo: the dust3r clone to import from; None reads $VGER_DUST3R_REPO, else dust3r must be
        importable already.
    """

    def __init__(
        self,
        weights: str | os.PathLike | None = None,
        device: str = "cuda",
        *,
        image_size: int = 512,
        scene_graph: str = "complete",
        niter: int = 300,
        schedule: str = "cosine",
        lr: float = 0.01,
        batch_size: int = 1,
        square_ok: bool | None = None,
        repo: str | os.PathLike | None = None,
    ):
        self.weights = resolve_weights(
            weights,
            ENV_DUST3R_WEIGHTS,
            what="DUSt3R weights",
            option="--weights dust3r=PATH (vger run) or weights=PATH",
            how_to_get=DUST3R_HOW_TO_GET,
            kind="file-or-dir",
            required=("config.json", "model.safetensors|pytorch_model.bin"),
        )
        if int(niter) < 0 or int(batch_size) < 1:
            raise ValueError(f"need niter >= 0 and batch_size >= 1, got {niter}, {batch_size}")
        self.device = str(device)
        self.image_size = int(image_size)
        self.scene_graph = str(scene_graph)
        self.niter = int(niter)
        self.schedule = str(schedule)
        self.lr = float(lr)
        self.batch_size = int(batch_size)
        self.square_ok = square_ok
        self.repo = repo if repo is not None else (os.environ.get(ENV_DUST3R_REPO) or None)
        self._loaded = None

    @classmethod
    def from_settings(cls, weights: str | None = None, device: str = "cuda", **options) -> Dust3rReconstructor:
        return cls(weights=weights, device=device, **options)

    def load(self) -> types.SimpleNamespace:
        """Imports torch and dust3r and loads the model (once)."""
        if self._loaded is not None:
            return self._loaded
        torch = import_torch()
        use_local_files_only()
        names = {
            "model": "dust3r.model",
            "image": "dust3r.utils.image",
            "pairs": "dust3r.image_pairs",
            "inference": "dust3r.inference",
            "cloud_opt": "dust3r.cloud_opt",
        }
        m = types.SimpleNamespace(
            **{k: import_module(v, install=DUST3R_INSTALL, repo=self.repo) for k, v in names.items()}
        )
        # A .pth checkpoint pickles its training arguments (argparse.Namespace), which torch >= 2.6
        # refuses under torch.load's default weights_only=True (naver/mast3r#114): allow that one class.
        safe = getattr(torch.serialization, "safe_globals", None)
        context = (
            safe([argparse.Namespace]) if (safe is not None and self.weights.is_file()) else contextlib.nullcontext()
        )
        with context, torch.device(self.device):  # the network is built in place, then loaded
            model = m.model.AsymmetricCroCo3DStereo.from_pretrained(str(self.weights))
        model = model.to(self.device).eval()
        self._loaded = types.SimpleNamespace(torch=torch, m=m, model=model)
        return self._loaded

    def reconstruct(self, video: Video) -> Reconstruction:
        frames, _ = prepare_frames(video.frames, "Dust3rReconstructor")
        loaded = self.load()
        torch, m, model = loaded.torch, loaded.m, loaded.model
        square_ok = getattr(model, "square_ok", False) if self.square_ok is None else self.square_ok
        with tempfile.TemporaryDirectory(prefix="vger-dust3r-") as tmp:
            paths = write_png_frames(frames, tmp)
            imgs = m.image.load_images(
                paths, size=self.image_size, square_ok=square_ok, verbose=False, patch_size=model.patch_size
            )
        n = len(imgs)
        if n == 1:
            imgs = [imgs[0], copy.deepcopy(imgs[0])]
            imgs[1]["idx"] = 1
            imgs[1]["instance"] = "1"
        pairs = m.pairs.make_pairs(imgs, scene_graph=self.scene_graph, prefilter=None, symmetrize=True)
        output = m.inference.inference(pairs, model, self.device, batch_size=self.batch_size, verbose=False)
        modes = m.cloud_opt.GlobalAlignerMode
        mode = modes.PointCloudOptimizer if len(imgs) > 2 else modes.PairViewer
        scene = m.cloud_opt.global_aligner(output, device=self.device, mode=mode, verbose=False)
        if mode == modes.PointCloudOptimizer:
            scene.compute_global_alignment(init="mst", niter=self.niter, schedule=self.schedule, lr=self.lr)
        with torch.no_grad():
            pts3d = [p.detach().float().cpu().numpy() for p in scene.get_pts3d()]
            conf = [c.detach().float().cpu().numpy() for c in scene.im_conf]
            c2w = scene.get_im_poses().detach().float().cpu().numpy()
            K = scene.get_intrinsics().detach().float().cpu().numpy()
        colors = float_images_to_uint8(np.concatenate([im["img"].numpy() for im in imgs]), (-1.0, 1.0))
        how = (
            f"global alignment {self.niter} iterations ({self.scene_graph} graph)"
            if mode == modes.PointCloudOptimizer
            else ("one frame as a duplicated pair" if n == 1 else "pair viewer")
        )
        source = f"dust3r {Path(self.weights).name}, {n} frame{'s' if n > 1 else ''}, {how}"
        return dust3r_to_reconstruction(pts3d, conf, c2w, K, colors, n_frames=n, source=source)
