"""The host-side interface between image/video models and the JAX side.

Every backend — the real ones (Seva, DUSt3R, VGGT, DepthAnything-V2) and the offline,
synthetic ones in ``vger_jax.host.offline`` — speaks in these values:

* ``Cameras``: pinhole cameras in the OpenCV convention (camera x right, y down, z forward),
  intrinsics ``K`` in pixels, camera-to-world ``c2w`` 4x4, one image size for all views.
* ``Video``: frames (N, H, W, 3) uint8 with the cameras they were *requested* at (a video
  generator is asked for poses; the reconstructor re-estimates them).
* ``Reconstruction``: a point set with colours, per-point confidence in the producing model's
  own units (``confidence_kind`` says which), the frame each point came from, and the
  cameras the reconstructor estimated.

Each value records whether it is ``synthetic`` and its ``source``, so a table built from the
offline backends can never be mistaken for a result of the real models.

All values are frozen dataclasses whose arrays are validated on construction and made
read-only, so a value handed from one stage to the next cannot be changed behind its back.
"""

from __future__ import annotations

import dataclasses
from typing import Protocol, runtime_checkable

import numpy as np

from vger_jax.cloud.types import (  # what a reconstructor's confidence means (named beside the cloud it travels with)
    CONFIDENCE_KIND_DUST3R,
    CONFIDENCE_KIND_NONE,
    CONFIDENCE_KIND_SYNTHETIC,
    CONFIDENCE_KIND_VGGT,
    PointCloud,
)

# Tolerance on c2w rotation blocks: |R^T R - I| and |det R - 1|. float32 poses written by
# other programs (Seva, DUSt3R) are orthonormal to ~1e-6; anything far off is a real bug.
ROTATION_TOLERANCE = 1e-4

# Confidence kinds and how each is filtered when the caller gives no threshold/percentile.
# ("threshold", t): keep confidence >= t; ("percentile", p): keep confidence >= the p-th
# percentile of the reconstruction's own confidences; None: the kind carries no information.
DEFAULT_CONFIDENCE_FILTERS: dict[str, tuple[str, float] | None] = {
    CONFIDENCE_KIND_NONE: None,
    # DUSt3R's get_masks() keeps conf > min_conf_thr, default 3.
    CONFIDENCE_KIND_DUST3R: ("threshold", 3.0),
    # VGGT's demo keeps points above the 50th percentile of confidence.
    CONFIDENCE_KIND_VGGT: ("percentile", 50.0),
    # Grazing angles beyond ~78 degrees and depth-discontinuity pixels fall below 0.2.
    CONFIDENCE_KIND_SYNTHETIC: ("threshold", 0.2),
}


def _readonly(array: np.ndarray) -> np.ndarray:
    array = np.array(array, copy=True)
    array.setflags(write=False)
    return array


@dataclasses.dataclass(frozen=True, eq=False)
class Cameras:
    """N pinhole cameras sharing one image size, OpenCV convention.

    Attributes:
      K: (N, 3, 3) float64 intrinsics in pixels; pixel (u, v) = (fx x/z + cx, fy y/z + cy),
        with the centre of the top-left pixel at (0.5, 0.5).
      c2w: (N, 4, 4) float64 camera-to-world transforms; columns 0-2 of the rotation are the
        camera's x (right), y (down) and z (forward) axes in world coordinates, column 3 its
        centre. World units are the producer's (metres for the synthetic scenes).
      width, height: image size in pixels.
    """

    K: np.ndarray
    c2w: np.ndarray
    width: int
    height: int

    def __post_init__(self):
        K = np.asarray(self.K, np.float64)
        c2w = np.asarray(self.c2w, np.float64)
        if K.ndim == 2:
            K = K[None]
        if c2w.ndim == 2:
            c2w = c2w[None]
        if K.ndim != 3 or K.shape[1:] != (3, 3):
            raise ValueError(f"Cameras.K must have shape (N, 3, 3), got {K.shape}")
        if c2w.ndim != 3 or c2w.shape[1:] != (4, 4):
            raise ValueError(f"Cameras.c2w must have shape (N, 4, 4), got {c2w.shape}")
        if len(K) != len(c2w):
            raise ValueError(f"Cameras: {len(K)} intrinsics for {len(c2w)} poses")
        if len(K) == 0:
            raise ValueError("Cameras: need at least one camera (got 0)")
        if not (np.all(np.isfinite(K)) and np.all(np.isfinite(c2w))):
            raise ValueError("Cameras: K and c2w must be finite")
        if not np.allclose(K[:, 2], [0.0, 0.0, 1.0]) or np.any(K[:, 1, 0] != 0.0):
            raise ValueError("Cameras.K: last row must be [0, 0, 1] and K[1, 0] = 0 (pinhole)")
        if np.any(K[:, 0, 0] <= 0) or np.any(K[:, 1, 1] <= 0):
            raise ValueError("Cameras.K: focal lengths must be positive")
        if not np.allclose(c2w[:, 3], [0.0, 0.0, 0.0, 1.0]):
            raise ValueError("Cameras.c2w: last row must be [0, 0, 0, 1]")
        R = c2w[:, :3, :3]
        ortho = np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)).max()
        det = np.abs(np.linalg.det(R) - 1.0).max()
        if ortho > ROTATION_TOLERANCE or det > ROTATION_TOLERANCE:
            raise ValueError(
                f"Cameras.c2w: rotation is not a proper rotation (|R^T R - I| = {ortho:.2e}, "
                f"|det R - 1| = {det:.2e}); scaled or mirrored poses are not allowed"
            )
        width, height = int(self.width), int(self.height)
        if width != self.width or height != self.height or width < 1 or height < 1:
            raise ValueError(f"Cameras: width and height must be positive integers, got {self.width}x{self.height}")
        object.__setattr__(self, "K", _readonly(K))
        object.__setattr__(self, "c2w", _readonly(c2w))
        object.__setattr__(self, "width", width)
        object.__setattr__(self, "height", height)

    def __len__(self) -> int:
        return len(self.K)

    def __getitem__(self, index) -> Cameras:
        """A subset of views: an int, a slice or an index array."""
        if isinstance(index, (int, np.integer)):
            index = [int(index)]
        return Cameras(self.K[index], self.c2w[index], self.width, self.height)

    @property
    def w2c(self) -> np.ndarray:
        """(N, 4, 4) world-to-camera transforms."""
        R = self.c2w[:, :3, :3]
        t = self.c2w[:, :3, 3]
        w2c = np.zeros_like(self.c2w)
        w2c[:, :3, :3] = np.swapaxes(R, 1, 2)
        w2c[:, :3, 3] = -np.einsum("nji,nj->ni", R, t)
        w2c[:, 3, 3] = 1.0
        return w2c

    @property
    def centers(self) -> np.ndarray:
        """(N, 3) camera centres in world coordinates."""
        return self.c2w[:, :3, 3].copy()

    @property
    def forward(self) -> np.ndarray:
        """(N, 3) unit viewing directions (camera +z) in world coordinates."""
        return self.c2w[:, :3, 2].copy()

    def pixel_rays(self, index: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Rays through the pixel centres of view ``index``.

        Returns (origins (H, W, 3), directions (H, W, 3)) in world coordinates; the direction
        of each ray has camera-frame z component 1, so a point at depth z along the ray is
        ``origin + z * direction`` (depth is distance along the optical axis, not the ray).
        """
        u, v = np.meshgrid(np.arange(self.width) + 0.5, np.arange(self.height) + 0.5)
        pix = np.stack([u, v, np.ones_like(u)], axis=-1)
        dirs_cam = pix @ np.linalg.inv(self.K[index]).T
        dirs = dirs_cam @ self.c2w[index, :3, :3].T
        origins = np.broadcast_to(self.c2w[index, :3, 3], dirs.shape)
        return np.array(origins), dirs

    def project(self, points: np.ndarray, index: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Projects world points (M, 3) into view ``index``: (pixels (M, 2), depth (M,))."""
        w2c = self.w2c[index]
        cam = np.asarray(points, np.float64) @ w2c[:3, :3].T + w2c[:3, 3]
        z = cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = (cam @ self.K[index].T)[:, :2] / z[:, None]
        return uv, z


@dataclasses.dataclass(frozen=True, eq=False)
class Video:
    """Frames of a (generated or captured) video.

    Attributes:
      frames: (N, H, W, 3) uint8 RGB. Frame 0 is the input view for a generated video.
      cameras: the cameras the frames were requested at (``len == N``, size W x H), or None
        for frames with no known poses (photos given to a reconstructor directly).
      synthetic: True when the frames were rendered from a known scene, not generated by a
        video model or captured.
      source: who made the frames, e.g. "rendered (synthetic): table" or "seva 1.1".
      frame_numbers: (N,) int64 index of each frame in the video it was taken from
        (``subsample_frames`` keeps them, so a reader can tell which frames were used).
    """

    frames: np.ndarray
    cameras: Cameras | None
    synthetic: bool
    source: str
    frame_numbers: np.ndarray | None = None

    def __post_init__(self):
        frames = np.asarray(self.frames)
        if frames.ndim != 4 or frames.shape[-1] != 3:
            raise ValueError(f"Video.frames must have shape (N, H, W, 3), got {frames.shape}")
        if frames.dtype != np.uint8:
            raise ValueError(f"Video.frames must be uint8, got {frames.dtype}")
        if len(frames) == 0:
            raise ValueError("Video: need at least one frame (got 0)")
        if self.cameras is not None:
            if len(self.cameras) != len(frames):
                raise ValueError(f"Video: {len(frames)} frames but {len(self.cameras)} cameras")
            if (self.cameras.height, self.cameras.width) != frames.shape[1:3]:
                raise ValueError(
                    f"Video: frames are {frames.shape[2]}x{frames.shape[1]} but cameras are "
                    f"{self.cameras.width}x{self.cameras.height}"
                )
        numbers = np.arange(len(frames)) if self.frame_numbers is None else np.asarray(self.frame_numbers)
        if numbers.shape != (len(frames),) or not np.issubdtype(numbers.dtype, np.integer):
            raise ValueError(
                f"Video.frame_numbers must be ({len(frames)},) integers, got {numbers.shape} {numbers.dtype}"
            )
        object.__setattr__(self, "frames", _readonly(frames))
        object.__setattr__(self, "frame_numbers", _readonly(numbers.astype(np.int64)))
        object.__setattr__(self, "synthetic", bool(self.synthetic))
        object.__setattr__(self, "source", str(self.source))

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def height(self) -> int:
        return int(self.frames.shape[1])

    @property
    def width(self) -> int:
        return int(self.frames.shape[2])


@dataclasses.dataclass(frozen=True, eq=False)
class Reconstruction:
    """A point set produced by a reconstructor (a 3D foundation model or a synthetic one).

    Attributes:
      points: (M, 3) float32 world points in the reconstructor's frame and units (may contain
        non-finite rows from real models; ``filter_by_confidence`` drops them).
      colors: (M, 3) uint8 RGB or None.
      confidence: (M,) float32 in the units of ``confidence_kind`` (see
        ``DEFAULT_CONFIDENCE_FILTERS``); all ones for kind "none".
      confidence_kind: which model's confidence this is.
      frame_index: (M,) int32 index, into the frames given to the reconstructor, of the view
        each point was unprojected from.
      cameras: the cameras the reconstructor estimated (the given ones for the synthetic
        backends, which know them), or None.
      synthetic: True when made by an offline, synthetic backend.
      source: who made it, e.g. "depth fusion of rendered depth (synthetic)".
    """

    points: np.ndarray
    colors: np.ndarray | None
    confidence: np.ndarray | None
    confidence_kind: str
    frame_index: np.ndarray
    cameras: Cameras | None
    synthetic: bool
    source: str

    def __post_init__(self):
        points = np.asarray(self.points, np.float32)
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"Reconstruction.points must have shape (M, 3), got {points.shape}")
        m = len(points)
        colors = self.colors
        if colors is not None:
            colors = np.asarray(colors)
            if colors.shape != (m, 3) or colors.dtype != np.uint8:
                raise ValueError(f"Reconstruction.colors must be ({m}, 3) uint8, got {colors.shape} {colors.dtype}")
        kind = str(self.confidence_kind)
        if self.confidence is None:
            if kind != CONFIDENCE_KIND_NONE:
                raise ValueError(f"Reconstruction: confidence is None but confidence_kind is {kind!r}")
            confidence = np.ones(m, np.float32)
        else:
            confidence = np.asarray(self.confidence, np.float32)
            if confidence.shape != (m,):
                raise ValueError(f"Reconstruction.confidence must have shape ({m},), got {confidence.shape}")
        frame_index = np.asarray(self.frame_index)
        if frame_index.shape != (m,) or not np.issubdtype(frame_index.dtype, np.integer):
            raise ValueError(
                f"Reconstruction.frame_index must be ({m},) integers, got {frame_index.shape} {frame_index.dtype}"
            )
        if m and frame_index.min() < 0:
            raise ValueError("Reconstruction.frame_index must be >= 0")
        if self.cameras is not None and m and frame_index.max() >= len(self.cameras):
            raise ValueError(
                f"Reconstruction.frame_index refers to frame {frame_index.max()} but there are "
                f"{len(self.cameras)} cameras"
            )
        object.__setattr__(self, "points", _readonly(points))
        object.__setattr__(self, "colors", None if colors is None else _readonly(colors))
        object.__setattr__(self, "confidence", _readonly(confidence))
        object.__setattr__(self, "confidence_kind", kind)
        object.__setattr__(self, "frame_index", _readonly(frame_index.astype(np.int32)))
        object.__setattr__(self, "synthetic", bool(self.synthetic))
        object.__setattr__(self, "source", str(self.source))

    def __len__(self) -> int:
        return len(self.points)

    def select(self, mask_or_index: np.ndarray) -> Reconstruction:
        """The points picked by a boolean mask (M,) or an index array; everything else kept."""
        sel = np.asarray(mask_or_index)
        return dataclasses.replace(
            self,
            points=self.points[sel],
            colors=None if self.colors is None else self.colors[sel],
            confidence=self.confidence[sel],  # pyright: ignore[reportOptionalSubscript]  (__post_init__ fills it: never None)
            frame_index=self.frame_index[sel],
        )

    def to_point_cloud(self):
        """The points as a ``vger_jax.cloud.PointCloud`` (the JAX side's input type)."""
        return PointCloud(
            points=np.array(self.points, np.float32),
            colors=None if self.colors is None else np.array(self.colors),
            confidence=np.array(self.confidence, np.float32),
            source=self.source,
        )


@runtime_checkable
class VideoGenerator(Protocol):
    """Makes a video from one image and the camera path to move along.

    ``trajectory`` holds the requested cameras, frame 0 being the input image's camera; the
    returned ``Video`` has ``len(trajectory)`` frames, frame 0 being the input view.
    ``seed`` makes a stochastic generator reproducible (deterministic ones ignore it).
    """

    def generate(self, image: np.ndarray, trajectory: Cameras, seed: int = 0) -> Video: ...


@runtime_checkable
class Reconstructor(Protocol):
    """Fuses the frames of a video into one point set with confidences and cameras.

    Real reconstructors use ``video.frames`` only (they re-estimate the cameras); the
    synthetic ones may use ``video.cameras``, which they say in their ``source``.
    """

    def reconstruct(self, video: Video) -> Reconstruction: ...


def uniform_frame_indices(n_frames: int, k: int) -> np.ndarray:
    """K indices spread uniformly over ``range(n_frames)``, always including 0 (and the last
    frame when K > 1). Raises ValueError unless 1 <= K <= n_frames."""
    n_frames, k = int(n_frames), int(k)
    if n_frames < 1:
        raise ValueError(f"cannot subsample a video with {n_frames} frames")
    if k < 1:
        raise ValueError(f"need K >= 1 frames, got K = {k}")
    if k > n_frames:
        raise ValueError(f"cannot take K = {k} frames from a video of {n_frames} frames (need K <= {n_frames})")
    if k == 1:
        return np.zeros(1, np.int64)
    # floor(x + 0.5) instead of np.round: numpy rounds half to even, which would make the
    # choice depend on parity; with K <= N consecutive values are >= 1 apart, so no repeats.
    return np.floor(np.arange(k) * (n_frames - 1) / (k - 1) + 0.5).astype(np.int64)


def subsample_frames(video: Video, k: int) -> Video:
    """K frames of ``video`` spread uniformly, the input frame 0 always kept (paper: K = 10).

    Raises ValueError for K < 1 or K > len(video).
    """
    idx = uniform_frame_indices(len(video), k)
    return Video(
        frames=video.frames[idx],
        cameras=None if video.cameras is None else video.cameras[idx],
        synthetic=video.synthetic,
        source=video.source,
        frame_numbers=video.frame_numbers[idx],  # pyright: ignore[reportOptionalSubscript]  (__post_init__ fills it: never None)
    )


def filter_by_confidence(
    recon: Reconstruction,
    threshold: float | None = None,
    percentile: float | None = None,
) -> Reconstruction:
    """Drops non-finite points and points of low confidence.

    Give ``threshold`` (keep confidence >= threshold, in the kind's own units) or
    ``percentile`` (keep confidence >= that percentile, 0-100, of this reconstruction's
    confidences), not both; with neither, the kind's default from
    ``DEFAULT_CONFIDENCE_FILTERS`` applies (kind "none": only non-finite points are dropped).

    Raises ValueError when no point survives, with the confidence range so the caller can
    choose a threshold that keeps some.
    """
    if threshold is not None and percentile is not None:
        raise ValueError("give threshold or percentile, not both")
    finite = np.all(np.isfinite(recon.points), axis=1) & np.isfinite(recon.confidence)  # pyright: ignore[reportCallIssue,reportArgumentType]  (__post_init__ fills it: never None)
    if threshold is None and percentile is None:
        if recon.confidence_kind not in DEFAULT_CONFIDENCE_FILTERS:
            raise ValueError(
                f"no default confidence filter for kind {recon.confidence_kind!r}; pass threshold= or "
                f"percentile= (known kinds: {sorted(DEFAULT_CONFIDENCE_FILTERS)})"
            )
        rule = DEFAULT_CONFIDENCE_FILTERS[recon.confidence_kind]
        if rule is not None:
            mode, value = rule
            threshold, percentile = (value, None) if mode == "threshold" else (None, value)
    if percentile is not None and not 0.0 <= percentile <= 100.0:
        raise ValueError(f"percentile must be in [0, 100], got {percentile}")
    keep = finite
    conf = recon.confidence
    if percentile is not None and finite.any():
        threshold = float(np.percentile(conf[finite], percentile))  # pyright: ignore[reportOptionalSubscript]  (__post_init__ fills it: never None)
    if threshold is not None:
        keep = keep & (conf >= threshold)  # pyright: ignore[reportOptionalOperand]  (__post_init__ fills it: never None)
    if not keep.any():
        if not finite.any():
            raise ValueError(f"reconstruction from {recon.source!r} has no finite points ({len(recon)} in all)")
        lo, med, hi = np.percentile(conf[finite], [0, 50, 100])  # pyright: ignore[reportOptionalSubscript]  (__post_init__ fills it: never None)
        raise ValueError(
            f"no point of the reconstruction from {recon.source!r} has confidence >= {threshold:g} "
            f"(kind {recon.confidence_kind!r}: min {lo:.3g}, median {med:.3g}, max {hi:.3g}); "
            f"try threshold={med:.3g} or percentile=50"
        )
    return recon.select(keep)
