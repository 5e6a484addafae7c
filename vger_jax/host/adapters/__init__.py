"""Adapters for the real models behind the host-side interface (PyTorch, imported lazily).

* ``SevaGenerator`` — Stable Virtual Camera, a ``VideoGenerator``.
* ``Dust3rReconstructor`` — DUSt3R with global alignment, a ``Reconstructor``.
* ``VGGTReconstructor`` — VGGT, a ``Reconstructor``.
* ``DepthAnythingV2Reconstructor`` — Depth Anything V2 on the input frame, the paper's
  single-view baseline, a ``Reconstructor``.

Importing this package imports neither torch nor any upstream package: constructing an
adapter checks its weight paths (raising ``MissingWeightsError`` at once), and the first
``generate`` / ``reconstruct`` (or ``load()``) imports torch and the upstream code (raising
``MissingPackageError`` that names what to install). Weights are local files only; the
adapters set HF_HUB_OFFLINE=1 / TRANSFORMERS_OFFLINE=1 before loading. docs/ADAPTERS.md says
how to install each upstream package and where to get the weights.

``make_video_generator(name, **settings)`` and ``make_reconstructor(name, **settings)``
build a real backend by name, e.g. ``make_reconstructor("vggt", weights="model.pt",
device="cuda")``; the synthetic backends (``RenderedVideo``, ``DepthFusion``,
``SingleViewDepth`` in ``vger_jax.host.offline``) need a known scene and are built there.
"""

from __future__ import annotations

from vger_jax.host.adapters._common import (
    ENV_DEPTH_ANYTHING_REPO,
    ENV_DEPTH_ANYTHING_WEIGHTS,
    ENV_DUST3R_REPO,
    ENV_DUST3R_WEIGHTS,
    ENV_SEVA_CLIP,
    ENV_SEVA_VAE,
    ENV_SEVA_WEIGHTS,
    ENV_VGGT_WEIGHTS,
    MissingPackageError,
    MissingWeightsError,
)
from vger_jax.host.adapters.depth_anything import DepthAnythingV2Reconstructor
from vger_jax.host.adapters.dust3r import Dust3rReconstructor
from vger_jax.host.adapters.seva import SevaGenerator
from vger_jax.host.adapters.vggt import VGGTReconstructor

VIDEO_GENERATORS = {"seva": SevaGenerator}
RECONSTRUCTORS = {
    "dust3r": Dust3rReconstructor,
    "vggt": VGGTReconstructor,
    "depth-anything": DepthAnythingV2Reconstructor,
}


def _make(kind: str, registry: dict, name: str, synthetic: str, settings: dict):
    if name not in registry:
        raise ValueError(
            f"unknown {kind} {name!r}; real backends: {', '.join(sorted(registry))} "
            f"(the synthetic {synthetic} is built from a scene in vger_jax.host.offline)"
        )
    return registry[name].from_settings(**settings)


def make_video_generator(name: str, **settings):
    """A real ``VideoGenerator`` by name ("seva"), e.g.
    ``make_video_generator("seva", weights=..., vae=..., clip=..., device="cuda")``.
    Unset paths are read from the environment (VGER_SEVA_WEIGHTS, VGER_SEVA_VAE,
    VGER_SEVA_CLIP). Raises ValueError for an unknown name, MissingWeightsError for a path
    that is not there."""
    return _make("video generator", VIDEO_GENERATORS, name, "'rendered' (RenderedVideo)", settings)


def make_reconstructor(name: str, **settings):
    """A real ``Reconstructor`` by name ("dust3r", "vggt", "depth-anything"), e.g.
    ``make_reconstructor("dust3r", weights="DUSt3R_ViTLarge_BaseDecoder_512_dpt.pth")``.
    Unset weights are read from VGER_DUST3R_WEIGHTS / VGER_VGGT_WEIGHTS /
    VGER_DEPTH_ANYTHING_WEIGHTS. Raises ValueError for an unknown name."""
    return _make("reconstructor", RECONSTRUCTORS, name, "'depth-fusion' (DepthFusion) / SingleViewDepth", settings)


def check_backend(name: str, **settings) -> str:
    """'' when the real backend ``name`` could be built with ``settings`` (its weight files
    exist and its upstream package is importable), else a sentence saying what is missing.
    Imports neither torch nor the upstream package."""
    import importlib.util

    registry = {**VIDEO_GENERATORS, **RECONSTRUCTORS}
    if name not in registry:
        return f"unknown backend {name!r} (real backends: {', '.join(sorted(registry))})"
    try:
        registry[name].from_settings(**settings)
    except (MissingWeightsError, ValueError) as err:
        return str(err)
    if importlib.util.find_spec("torch") is None:
        return "PyTorch is not installed (pip install torch)"
    return ""


__all__ = [
    "check_backend",
    "DepthAnythingV2Reconstructor",
    "Dust3rReconstructor",
    "ENV_DEPTH_ANYTHING_REPO",
    "ENV_DEPTH_ANYTHING_WEIGHTS",
    "ENV_DUST3R_REPO",
    "ENV_DUST3R_WEIGHTS",
    "ENV_SEVA_CLIP",
    "ENV_SEVA_VAE",
    "ENV_SEVA_WEIGHTS",
    "ENV_VGGT_WEIGHTS",
    "MissingPackageError",
    "MissingWeightsError",
    "RECONSTRUCTORS",
    "SevaGenerator",
    "VGGTReconstructor",
    "VIDEO_GENERATORS",
    "make_reconstructor",
    "make_video_generator",
]
