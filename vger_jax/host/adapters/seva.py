"""Stable Virtual Camera (Stability-AI/stable-virtual-camera, package ``seva``) as a
``VideoGenerator``.

The generator runs Seva's single-image task ``img2trajvid_s-prob`` the way the repository's
``demo.py`` (``parse_task``) sets it up — input frame 0, anchor frames spread over the
targets for the first pass, two-pass sampling through ``seva.eval.run_one_scene`` — but along
the camera path the caller asks for (``vger_jax.host.camera_path`` mirrors Seva's presets, and
``SevaGenerator.preset_trajectory`` calls Seva's own ``get_preset_pose_fov``). The sampling
options are those that ``docs/CLI_USAGE.md`` recommends for the task: guiders (1, 2), cfg
(4.0, 2.0), camera_scale 2.0, 50 steps, chunk strategy "interp", the input kept as frame 0.

Seva re-centres and rescales the poses it is given (``seva.eval.get_value_dict``), so the
world units of the trajectory do not matter to it; the returned ``Video`` carries the
requested cameras (with the intrinsics moved to Seva's 576x576 working image).

Split: the pure-numpy half (``seva_intrinsics_to_pixels``, ``cover_resize_and_crop``,
``seva_conditioning``, ``read_png_frames``) is tested on any machine; ``SevaGenerator.load``
and ``generate`` import torch and ``seva`` and need a CUDA GPU (``seva.eval.do_sample`` runs on
"cuda").
"""

from __future__ import annotations

import contextlib
import importlib.util
import logging
import math
import os
import sys
import tempfile
import types
import warnings
from pathlib import Path

import numpy as np

from vger_jax.host.adapters._common import (
    ENV_SEVA_CLIP,
    ENV_SEVA_VAE,
    ENV_SEVA_WEIGHTS,
    crop_intrinsics,
    import_module,
    import_torch,
    read_png_frames,
    resize_image,
    resolve_weights,
    scale_intrinsics,
    to_rgb_uint8,
    use_local_files_only,
    write_png_frames,
)
from vger_jax.host.interface import Cameras, Video

log = logging.getLogger("vger_jax.host.adapters.seva")

SEVA_TASK = "img2trajvid_s-prob"
SEVA_WEIGHT_NAME = "modelv1.1.safetensors"
SEVA_IMAGE_SIZE = (576, 576)  # (W, H): demo.py's VERSION_DICT
SEVA_CONTEXT_FRAMES = 21  # T: frames per forward pass
# The latents are 1/8 of the image and the UNet halves them three times (run_one_scene asserts
# the short side is a multiple of F * 2**3 = 64 when it resizes itself).
SEVA_SIZE_MULTIPLE = 64
CLIP_MODEL = "ViT-H-14"  # seva.modules.conditioner.CLIPConditioner, tag laion2b_s32b_b79k

SEVA_INSTALL = (
    "git clone https://github.com/Stability-AI/stable-virtual-camera && pip install -e stable-virtual-camera "
    "(torch >= 2.6; this is NOT the unrelated PyPI package named 'seva'; gradio, which seva.sampling imports for "
    "its GUI, may be left out: the adapter stands in for it); or pass repo=<clone> with those dependencies installed"
)
SEVA_HOW_TO_GET = (
    "accept the licence at https://huggingface.co/stabilityai/stable-virtual-camera, then "
    f"`huggingface-cli download stabilityai/stable-virtual-camera {SEVA_WEIGHT_NAME} --local-dir DIR` "
    f"and pass DIR/{SEVA_WEIGHT_NAME} (or DIR)"
)
VAE_HOW_TO_GET = (
    "`huggingface-cli download stabilityai/stable-diffusion-2-1-base --include 'vae/*' --local-dir DIR` "
    "and pass DIR/vae (a diffusers AutoencoderKL folder: config.json + diffusion_pytorch_model.safetensors)"
)
CLIP_HOW_TO_GET = (
    "`huggingface-cli download laion/CLIP-ViT-H-14-laion2B-s32B-b79K open_clip_pytorch_model.bin --local-dir DIR` "
    "(or open_clip_model.safetensors) and pass that file"
)


# --------------------------------------------------------------------------- pure numpy


def seva_intrinsics_to_pixels(K_normalized: np.ndarray, width: int, height: int) -> np.ndarray:
    """Seva's normalised intrinsics (``get_default_intrinsics``: row 0 in units of the width,
    row 1 in units of the height, principal point (0.5, 0.5)) -> pixel intrinsics, as
    demo.py does (``Ks[:, :2] *= [W, H]``). Seva's pixel grid has its centres at +0.5, the
    interface's convention, so no shift is needed."""
    return scale_intrinsics(K_normalized, width, height)


def pixels_to_seva_intrinsics(K: np.ndarray, width: int, height: int) -> np.ndarray:
    """Inverse of ``seva_intrinsics_to_pixels`` (what ``run_one_scene`` does with
    ``K[0] /= W; K[1] /= H``)."""
    return scale_intrinsics(K, 1.0 / width, 1.0 / height)


def cover_resize_and_crop(image: np.ndarray, K: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Brings an image and its intrinsics to Seva's working size the way
    ``seva.eval.transform_img_and_K(mode="crop")`` does: scale so the image covers
    ``width`` x ``height`` (factor max(W/w, H/h), sizes rounded up), then crop the centre.

    Args:
      image: (h, w, 3) uint8. K: (..., 3, 3) pixel intrinsics of that image.
    Returns: the (height, width, 3) image and the intrinsics of the crop. Doing this here
    makes Seva's own transform an identity, so the returned intrinsics are exactly those
    Seva conditions on.
    """
    h, w = image.shape[:2]
    factor = max(width / w, height / h)
    rw, rh = int(math.ceil(factor * w)), int(math.ceil(factor * h))
    resized = image if (rw, rh) == (w, h) else resize_image(image, rw, rh)
    left = min(max(0, int(0.5 * rw) - width // 2), rw - width)
    top = min(max(0, int(0.5 * rh) - height // 2), rh - height)
    crop = np.ascontiguousarray(resized[top : top + height, left : left + width])
    K = crop_intrinsics(scale_intrinsics(K, rw / w, rh / h), left, top)
    return crop, K


def seva_conditioning(cameras: Cameras, num_anchors: int) -> dict:
    """The camera inputs of ``run_one_scene`` for ``img2trajvid_s-prob``, as demo.py's
    ``parse_task`` builds them: frame 0 is the input, frames 1..N-1 the targets, and
    ``num_anchors`` anchor cameras at ``linspace(1, N - 1, num_anchors)`` (rounded to the
    nearest target) are generated in the first pass.

    Returns a dict of numpy arrays / lists: c2w (N, 3, 4) float32 OpenCV camera-to-world,
    K (N, 3, 3) float32 pixel intrinsics, input_indices [0], anchor_indices (the float
    positions Seva's second pass orders by), anchor_c2w (A, 3, 4), anchor_K (A, 3, 3).
    """
    n = len(cameras)
    if n < 2:
        raise ValueError(f"Seva needs a trajectory of at least 2 cameras (the input and a target), got {n}")
    if num_anchors < 1:
        raise ValueError(f"Seva needs at least one anchor frame, got {num_anchors}")
    anchor_indices = np.linspace(1, n - 1, num_anchors).tolist()
    rounded = [round(i) for i in anchor_indices]  # demo.py rounds the same way
    c2w = cameras.c2w[:, :3, :].astype(np.float32)
    K = cameras.K.astype(np.float32)
    return {
        "c2w": c2w,
        "K": K,
        "input_indices": [0],
        "anchor_indices": anchor_indices,
        "anchor_c2w": c2w[rounded],
        "anchor_K": K[rounded],
    }


def seva_frames_to_video(frames: np.ndarray, input_image: np.ndarray, cameras: Cameras, source: str) -> Video:
    """The generated frames as a ``Video``. Frame 0 is replaced by the exact input image:
    Seva returns the input as frame 0 too, but through a float round trip that truncates
    (``save_output`` casts (x + 1) / 2 * 255 to uint8), so it can be one level darker."""
    frames = np.array(frames)
    if frames.shape[1:3] != input_image.shape[:2]:
        raise ValueError(
            f"Seva wrote {frames.shape[2]}x{frames.shape[1]} frames for a "
            f"{input_image.shape[1]}x{input_image.shape[0]} input"
        )
    frames[0] = input_image
    return Video(frames=frames, cameras=cameras, synthetic=False, source=source)


# --------------------------------------------------------------------------- gradio


class _GradioProgressStandIn:
    """``gradio.Progress`` as Seva's sampler sees it without gradio: a type for its
    annotations (``global_pbar: gr.Progress | None``). The adapter passes no progress bar, so
    nothing constructs one; if anything does, it says why it cannot."""

    def __init__(self, *args, **kwargs):
        raise RuntimeError(
            "gradio is not installed: vger_jax's Seva adapter put a stand-in for it in sys.modules "
            "while importing seva (seva.sampling only names gr.Progress in annotations); a gradio "
            "progress bar cannot be made. Install gradio to use Seva's GUI."
        )


def make_gradio_stand_in() -> types.ModuleType:
    """A module named ``gradio`` holding only ``Progress`` (``_GradioProgressStandIn``),
    marked ``__vger_stand_in__ = True``."""
    module = types.ModuleType("gradio", "vger_jax stand-in for gradio while seva imports (no GUI)")
    module.Progress = _GradioProgressStandIn  # pyright: ignore[reportAttributeAccessIssue]  (attributes of a stand-in module)
    module.__vger_stand_in__ = True  # pyright: ignore[reportAttributeAccessIssue]  (attributes of a stand-in module)
    return module


@contextlib.contextmanager
def gradio_stand_in():
    """While seva's modules import: if gradio cannot be imported, a stand-in module is put in
    ``sys.modules["gradio"]`` and taken out again afterwards (seva.sampling keeps its
    reference as ``gr``; nothing else in the process sees a fake gradio). ``seva/sampling.py``
    imports gradio at module level only for ``gr.Progress`` in two annotations (the GUI's
    progress bar, ``global_pbar``, None unless the GUI runs); upstream code is not edited.
    A real gradio, when installed, is used as is."""
    present = "gradio" in sys.modules and sys.modules["gradio"] is not None
    if present or importlib.util.find_spec("gradio") is not None:
        yield False
        return
    previous = sys.modules.get("gradio", _MISSING)
    sys.modules["gradio"] = make_gradio_stand_in()
    log.info("gradio is not installed; a stand-in serves seva.sampling's annotations")
    try:
        yield True
    finally:
        if previous is _MISSING:
            sys.modules.pop("gradio", None)
        else:
            sys.modules["gradio"] = previous  # pyright: ignore[reportArgumentType]  (a module once _MISSING is ruled out)


_MISSING = object()


# --------------------------------------------------------------------------- Seva's MP4 copies


class _ImageioWithoutVideo:
    """``imageio.v3`` as ``seva.eval`` sees it while the adapter runs ``run_one_scene``: every
    call passes through, except ``imwrite`` to a ``.mp4`` file, which is skipped.

    ``seva.eval.save_output`` writes each output twice, as an MP4 (``iio.imwrite(...mp4,
    fps=..., macro_block_size=1, ffmpeg_log_level=...)``, imageio's ffmpeg plugin, i.e. the
    imageio-ffmpeg package and its ~30 MB ffmpeg binary) and, for images, as one PNG per frame.
    The adapter reads only the PNGs, from a temporary folder that is deleted afterwards, so the
    MP4s are never used; without imageio-ffmpeg imageio would pick another plugin by extension
    and fail on ``fps``. Skipping them keeps ffmpeg out of Seva's requirements here."""

    def __init__(self, iio):
        self._iio = iio
        self.skipped: list[str] = []

    def __getattr__(self, name):
        return getattr(self._iio, name)

    def imwrite(self, uri, image, *args, **kwargs):
        if isinstance(uri, (str, os.PathLike)) and os.fspath(uri).lower().endswith(".mp4"):
            self.skipped.append(os.fspath(uri))
            return None
        return self._iio.imwrite(uri, image, *args, **kwargs)


@contextlib.contextmanager
def without_mp4_writes(module):
    """While active, ``module.iio`` (``seva.eval``'s ``import imageio.v3 as iio``) is an
    ``_ImageioWithoutVideo`` around it; put back afterwards. Upstream code is not edited."""
    real = module.iio
    proxy = _ImageioWithoutVideo(real)
    module.iio = proxy
    try:
        yield proxy
    finally:
        module.iio = real
        if proxy.skipped:
            log.debug("skipped Seva's %d MP4 copies (the adapter reads the PNG frames)", len(proxy.skipped))


# --------------------------------------------------------------------------- model


class SevaGenerator:
    """``VideoGenerator`` backed by Stable Virtual Camera.

    Args:
      weights: Seva's ``modelv1.1.safetensors`` (or the folder holding it); None reads
        $VGER_SEVA_WEIGHTS.
      vae: the SD-2.1 VAE folder (diffusers ``AutoencoderKL``: config.json +
        diffusion_pytorch_model.safetensors); None reads $VGER_SEVA_VAE.
      clip: the open_clip ViT-H-14 laion2b_s32b_b79k checkpoint file; None reads
        $VGER_SEVA_CLIP.
      device: a CUDA device ("cuda", "cuda:1").
      model_version: passed to ``seva.utils.load_model``.
      num_steps, cfg, camera_scale, guider_types, chunk_strategy: sampling options (defaults
        from docs/CLI_USAGE.md for img2trajvid_s-prob).
      context_frames: T, frames per forward pass (21).
      image_size: (W, H) working size, multiples of 64 (576 x 576).
      repo: a source checkout of stable-virtual-camera to import from, if not installed.

    The paths are checked on construction (no torch import); the models load on the first
    ``generate`` (or ``load()``), with HF_HUB_OFFLINE=1 so nothing is downloaded.
    """

    def __init__(
        self,
        weights: str | os.PathLike | None = None,
        vae: str | os.PathLike | None = None,
        clip: str | os.PathLike | None = None,
        device: str = "cuda",
        *,
        model_version: float = 1.1,
        num_steps: int = 50,
        cfg: tuple[float, float] = (4.0, 2.0),
        camera_scale: float = 2.0,
        guider_types: tuple[int, int] = (1, 2),
        chunk_strategy: str = "interp",
        context_frames: int = SEVA_CONTEXT_FRAMES,
        image_size: tuple[int, int] = SEVA_IMAGE_SIZE,
        repo: str | os.PathLike | None = None,
    ):
        path = resolve_weights(
            weights,
            ENV_SEVA_WEIGHTS,
            what="Seva weights",
            option="--weights seva=PATH (vger run) or weights=PATH",
            how_to_get=SEVA_HOW_TO_GET,
            kind="file-or-dir",
            required=(SEVA_WEIGHT_NAME,),
        )
        if path.is_dir():
            self.weights_dir, self.weight_name = path, SEVA_WEIGHT_NAME
        else:
            self.weights_dir, self.weight_name = path.parent, path.name
        self.vae = resolve_weights(
            vae,
            ENV_SEVA_VAE,
            what="Seva's VAE (SD 2.1)",
            option="--weights seva.vae=DIR (vger run) or vae=DIR",
            how_to_get=VAE_HOW_TO_GET,
            kind="dir",
            required=("config.json", "diffusion_pytorch_model.safetensors|diffusion_pytorch_model.bin"),
        )
        self.clip = resolve_weights(
            clip,
            ENV_SEVA_CLIP,
            what="Seva's CLIP image encoder (open_clip ViT-H-14)",
            option="--weights seva.clip=FILE (vger run) or clip=FILE",
            how_to_get=CLIP_HOW_TO_GET,
            kind="file",
        )
        width, height = (int(s) for s in image_size)
        if width % SEVA_SIZE_MULTIPLE or height % SEVA_SIZE_MULTIPLE or width < 64 or height < 64:
            raise ValueError(f"Seva's image_size must be multiples of {SEVA_SIZE_MULTIPLE}, got {width}x{height}")
        if int(num_steps) < 1 or int(context_frames) < 3:
            raise ValueError(f"need num_steps >= 1 and context_frames >= 3, got {num_steps}, {context_frames}")
        if len(tuple(cfg)) != 2 or len(tuple(guider_types)) != 2:
            raise ValueError("cfg and guider_types take one value per pass (two)")
        self.device = str(device)
        self.model_version = float(model_version)
        self.num_steps = int(num_steps)
        self.cfg = tuple(float(c) for c in cfg)
        self.camera_scale = float(camera_scale)
        self.guider_types = tuple(int(g) for g in guider_types)
        self.chunk_strategy = str(chunk_strategy)
        self.context_frames = int(context_frames)
        self.image_size = (width, height)
        self.repo = repo
        self._loaded = None

    @classmethod
    def from_settings(cls, weights: str | None = None, device: str = "cuda", **options) -> SevaGenerator:
        """The constructor under the factory's calling convention (``make_video_generator``)."""
        return cls(weights=weights, device=device, **options)

    # -- loading

    def _modules(self) -> types.SimpleNamespace:
        torch = import_torch()
        use_local_files_only()
        names = {
            "eval": "seva.eval",
            "geometry": "seva.geometry",
            "utils": "seva.utils",
            "model": "seva.model",
            "autoencoder": "seva.modules.autoencoder",
            "conditioner": "seva.modules.conditioner",
            "sampling": "seva.sampling",
        }
        with gradio_stand_in():
            mods = {k: import_module(v, install=SEVA_INSTALL, repo=self.repo) for k, v in names.items()}
        return types.SimpleNamespace(torch=torch, **mods)

    def load(self) -> types.SimpleNamespace:
        """Imports torch and seva and builds the model, VAE, CLIP conditioner and denoiser
        (once). Raises MissingPackageError naming what to install, RuntimeError without CUDA."""
        if self._loaded is not None:
            return self._loaded
        m = self._modules()
        torch = m.torch
        if not self.device.startswith("cuda") or not torch.cuda.is_available():
            raise RuntimeError(
                f"Seva needs a CUDA GPU (seva.eval.do_sample runs on 'cuda'); device={self.device!r}, "
                f"torch.cuda.is_available()={torch.cuda.is_available()}"
            )
        model = m.model.SGMWrapper(
            m.utils.load_model(
                model_version=self.model_version,
                pretrained_model_name_or_path=str(self.weights_dir),
                weight_name=self.weight_name,
                device="cpu",
                verbose=False,
            ).eval()
        ).to(self.device)
        ae = self._local_autoencoder(m).to(self.device)
        conditioner = self._local_conditioner(m).to(self.device)
        denoiser = m.sampling.DiscreteDenoiser(num_idx=1000, device=self.device)
        self._loaded = types.SimpleNamespace(m=m, model=model, ae=ae, conditioner=conditioner, denoiser=denoiser)
        return self._loaded

    def _local_autoencoder(self, m):
        # seva.modules.autoencoder.AutoEncoder.__init__ asks diffusers for the hub id
        # "stabilityai/stable-diffusion-2-1-base"; for the duration of the constructor its
        # module-level AutoencoderKL is swapped for one that reads the local folder instead.
        real = m.autoencoder.AutoencoderKL
        folder = str(self.vae)

        def from_pretrained(name, subfolder=None, **kwargs):
            log.info("loading Seva's VAE from %s (upstream asks for %s/%s)", folder, name, subfolder)
            kwargs.pop("force_download", None)
            return real.from_pretrained(folder, local_files_only=True, **kwargs)

        m.autoencoder.AutoencoderKL = types.SimpleNamespace(from_pretrained=from_pretrained)
        try:
            return m.autoencoder.AutoEncoder(chunk_size=1)
        finally:
            m.autoencoder.AutoencoderKL = real

    def _local_conditioner(self, m):
        # Likewise CLIPConditioner.__init__ asks open_clip for tag "laion2b_s32b_b79k";
        # open_clip accepts a checkpoint file path as `pretrained`.
        real = m.conditioner.open_clip
        path = str(self.clip)

        def create_model_and_transforms(name, pretrained=None, **kwargs):
            log.info("loading Seva's CLIP %s from %s (upstream asks for tag %s)", name, path, pretrained)
            return real.create_model_and_transforms(name, pretrained=path, **kwargs)

        m.conditioner.open_clip = types.SimpleNamespace(create_model_and_transforms=create_model_and_transforms)
        try:
            return m.conditioner.CLIPConditioner()
        finally:
            m.conditioner.open_clip = real

    # -- presets

    def preset_trajectory(
        self,
        preset: str,
        n_frames: int,
        *,
        fov_deg: float = 54.0,
        look_at_depth: float = 10.0,
        zoom_factor: float | None = None,
    ) -> Cameras:
        """Seva's own preset path (``seva.geometry.get_preset_pose_fov``, presets orbit,
        spiral, lemniscate, roll, zoom-in/out, dolly zoom-in/out, move-*), started at the
        identity pose and looking at (0, 0, ``look_at_depth``) as demo.py does, with
        ``get_default_intrinsics`` turned into pixel intrinsics of Seva's working size.
        Needs torch and seva (no GPU)."""
        m = self._modules()
        torch = m.torch
        poses, fovs = m.geometry.get_preset_pose_fov(
            option=preset,
            num_frames=int(n_frames),
            start_w2c=torch.eye(4),
            look_at=torch.tensor([0.0, 0.0, float(look_at_depth)]),
            fov=float(np.deg2rad(fov_deg)),
            zoom_factor=zoom_factor,
        )
        width, height = self.image_size
        K_norm = m.geometry.get_default_intrinsics(torch.as_tensor(np.asarray(fovs)), aspect_ratio=width / height)
        K = seva_intrinsics_to_pixels(K_norm.numpy(), width, height)
        return Cameras(K=K, c2w=np.asarray(poses, np.float64), width=width, height=height)

    # -- generation

    def generate(self, image: np.ndarray, trajectory: Cameras, seed: int = 0) -> Video:
        image = to_rgb_uint8(image, "SevaGenerator")
        if image.shape[:2] != (trajectory.height, trajectory.width):
            raise ValueError(
                f"the input image is {image.shape[1]}x{image.shape[0]} but the trajectory's cameras are "
                f"{trajectory.width}x{trajectory.height}"
            )
        n = len(trajectory)
        if n < 2:
            raise ValueError(f"Seva needs a trajectory of at least 2 cameras (the input and a target), got {n}")
        width, height = self.image_size
        if min(image.shape[:2]) < min(width, height) // 2:
            warnings.warn(
                f"SevaGenerator: the {image.shape[1]}x{image.shape[0]} px input is upsampled to Seva's "
                f"{width}x{height}; expect a blurry video",
                stacklevel=2,
            )
        prepared, K = cover_resize_and_crop(image, trajectory.K, width, height)
        cameras = Cameras(K=K, c2w=trajectory.c2w, width=width, height=height)

        loaded = self.load()
        m, torch = loaded.m, loaded.m.torch
        options = {
            "chunk_strategy": self.chunk_strategy,
            "video_save_fps": 30.0,
            "beta_linear_start": 5e-6,
            "log_snr_shift": 2.4,
            "guider_types": list(self.guider_types),
            "cfg": list(self.cfg),
            "camera_scale": self.camera_scale,
            "num_steps": self.num_steps,
            "cfg_min": 1.2,
            "encoding_t": 1,
            "decoding_t": 1,
            "replace_or_include_input": True,
            "save_input": False,
            "save_first_pass": False,
        }
        version_dict = {"H": height, "W": width, "T": self.context_frames, "C": 4, "f": 8, "options": options}
        num_anchors = m.eval.infer_prior_stats(
            self.context_frames, 1, num_total_frames=n - 1, version_dict=version_dict
        )
        cond = seva_conditioning(cameras, int(num_anchors))
        with tempfile.TemporaryDirectory(prefix="vger-seva-") as tmp:
            input_path = write_png_frames(prepared[None], Path(tmp) / "input_image")[0]
            image_cond = {
                "img": [input_path] + [None] * (n - 1),
                "input_indices": cond["input_indices"],
                "prior_indices": cond["anchor_indices"],
            }
            camera_cond = {
                "c2w": torch.from_numpy(cond["c2w"]),
                "K": torch.from_numpy(cond["K"]),
                "input_indices": list(range(n)),
            }
            save_path = Path(tmp) / "scene"
            with without_mp4_writes(m.eval):
                for _ in m.eval.run_one_scene(
                    SEVA_TASK,
                    version_dict,
                    model=loaded.model,
                    ae=loaded.ae,
                    conditioner=loaded.conditioner,
                    denoiser=loaded.denoiser,
                    image_cond=image_cond,
                    camera_cond=camera_cond,
                    save_path=str(save_path),
                    use_traj_prior=True,
                    traj_prior_Ks=torch.from_numpy(cond["anchor_K"]),
                    traj_prior_c2ws=torch.from_numpy(cond["anchor_c2w"]),
                    seed=int(seed),
                ):
                    pass
            frames = read_png_frames(save_path / "samples-rgb", expected=n)
        source = (
            f"seva {self.model_version:g} ({SEVA_TASK}, {self.num_steps} steps, cfg {self.cfg[0]:g}/{self.cfg[1]:g}, "
            f"camera_scale {self.camera_scale:g}, seed {int(seed)})"
        )
        return seva_frames_to_video(frames, prepared, cameras, source)
