"""Video generators and reconstructors by name, their weights, and the cameras they are asked for.

The offline backends (``rendered``, ``depth-fusion``, ``single-view-depth``) render and fuse a
known synthetic scene and are labelled synthetic everywhere; the real ones (``seva``,
``dust3r``, ``vggt``, ``depth-anything``) live in ``vger_jax.host.adapters`` and need PyTorch,
the upstream package and local weights.
"""

from __future__ import annotations

import numpy as np

from vger_jax.host import adapters
from vger_jax.host.cameras import camera_path, look_at_camera
from vger_jax.host.offline import DepthFusion, RenderedVideo, SingleViewDepth
from vger_jax.pipeline.settings import (
    FUSION_BACKENDS,
    SINGLE_VIEW_BACKENDS,
    VIDEO_BACKENDS,
    RunSettings,
)
from vger_jax.scenes import get_scene

# Seva's field of view when the input image comes with no intrinsics (UPSTREAM.md).
DEFAULT_REAL_FOV_DEG = 54.0
# Distance of the look-at point in front of the input camera for real images (scene units are
# arbitrary: the reconstructor re-estimates cameras; Seva's camera_scale is 2.0).
DEFAULT_REAL_LOOK_AT_DEPTH = 2.0


def scene_of(settings: RunSettings):
    """The synthetic ``Scene`` the run renders, or None for a real image."""
    return None if settings.scene is None else get_scene(settings.scene)


def weights_of(settings: RunSettings, backend: str | None) -> str | None:
    """The local weight path given for ``backend`` (None: its environment variable)."""
    return None if backend is None else dict(settings.weights).get(backend)


def backend_settings(settings: RunSettings, backend: str) -> dict:
    """Keyword settings of a real backend: ``weights`` from ``--weights NAME=PATH``, further
    paths from ``NAME.OPTION=PATH`` entries (e.g. ``seva.vae=DIR``, ``seva.clip=FILE``,
    ``dust3r.repo=DIR``), and the torch device."""
    out = {"weights": weights_of(settings, backend), "device": settings.torch_device}
    prefix = backend + "."
    out.update({key[len(prefix) :]: value for key, value in settings.weights if key.startswith(prefix)})
    return out


def make_video_generator(settings: RunSettings):
    """The ``VideoGenerator`` named by ``settings.video``."""
    if settings.video == "rendered":
        return RenderedVideo(scene_of(settings))
    return adapters.make_video_generator(settings.video, **backend_settings(settings, settings.video))


def make_reconstructor(name: str, settings: RunSettings):
    """The ``Reconstructor`` named ``name`` (a fusion or single-view backend)."""
    if name == "depth-fusion":
        return DepthFusion(scene_of(settings), seed=settings.seed)
    if name == "single-view-depth":
        return SingleViewDepth(scene_of(settings), seed=settings.seed)
    return adapters.make_reconstructor(name, **backend_settings(settings, name))


def real_backends(settings: RunSettings) -> list[str]:
    """The real (model-backed) backends the run uses."""
    assert settings.single_view is not None  # __post_init__ replaces a None by a name
    names = [settings.video] if VIDEO_BACKENDS[settings.video] == "real" else []
    return names + [
        n
        for n in (settings.fusion, settings.single_view)
        if {**FUSION_BACKENDS, **SINGLE_VIEW_BACKENDS}.get(n) == "real"
    ]


def check_real_backends(settings: RunSettings) -> None:
    """Raises (naming the file or variable) when a real backend's weights are missing; imports no torch."""
    names = real_backends(settings)
    if not names:
        return
    for name in names:
        maker = adapters.make_video_generator if name in VIDEO_BACKENDS else adapters.make_reconstructor
        maker(name, **backend_settings(settings, name))


def input_camera(settings: RunSettings, width: int, height: int):
    """The camera of the input view: the scene's, or (real image) identity pose with Seva's FOV."""
    scene = scene_of(settings)
    if scene is not None:
        return scene.input_camera(width, height)
    # OpenCV convention: the camera at the origin looking down +z, image up = -y.
    return look_at_camera(
        np.zeros(3),
        np.array([0.0, 0.0, DEFAULT_REAL_LOOK_AT_DEPTH]),
        width,
        height,
        DEFAULT_REAL_FOV_DEG,
        up=(0.0, -1.0, 0.0),
    )


def video_trajectory(settings: RunSettings, width: int, height: int):
    """The requested camera path: ``n_frames`` cameras along the preset; frame 0 is the input view."""
    scene = scene_of(settings)
    first = input_camera(settings, width, height)
    if scene is not None:
        return scene.video_cameras(settings.n_frames, width, height, preset=settings.camera_preset)
    return camera_path(
        settings.camera_preset or "orbit",
        settings.n_frames,
        first,
        np.array([0.0, 0.0, DEFAULT_REAL_LOOK_AT_DEPTH]),
        up=(0.0, -1.0, 0.0),
    )
