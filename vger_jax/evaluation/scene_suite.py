"""The synthetic benchmark: the paper's Sec. 4 protocol run on the synthetic scene suite.

Everything here is synthetic: the "video generator" is a renderer of the known scene and the
"3D foundation models" are exact depth (with an error model for the monocular baseline), so
the numbers measure the pipeline's geometry (coverage, monocular boundary errors, the UDF,
the policy), not Seva, DUSt3R, VGGT or DepthAnything-V2.

Per scene (``prepare_case``):

* the input image: a render from the scene's input camera;
* the video: ``n_frames`` renders along the scene's default camera path, frame 0 the input;
* the ground truth: ``reference_points`` points uniform by area on every exposed surface
  (``Scene.reference_points``), standing in for the paper's DUSt3R-on-all-photos, and its
  normalisation to [-1, 1], shared by every method (see ``metrics.reconstruction``).

Methods (``METHODS``):

* ``single_smeared``: ``SingleViewDepth`` with boundary smearing (the monocular baseline);
* ``single_exact``: ``SingleViewDepth.exact`` (one view, exact depth: only occlusion errs);
* ``fusion``: ``DepthFusion`` of K frames subsampled uniformly (the VGER path, K = 10).

Trajectories (``evaluate_trajectories``): on each reconstruction a field is built — a UDF
fitted by ``vger_jax.udf.fit_udf`` (``udf_field``), or the exact distance to the same |P|
points (``cloud_field``: what a perfect fit would give) — and the metric policy (paper
values k = 20, beta = 100, eps = 1e-8, in the normalised frame) is rolled out from jittered
copies of the scene's starts; the same starts are rolled out on the exact geometry, and the
normalised discrete Fréchet distance between the two, success (goal reached, no collision
with the true solid) and collision rates are reported.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from vger_jax.cloud import PointCloud, Similarity, normalize_cloud
from vger_jax.host.interface import Reconstruction, Video, filter_by_confidence, subsample_frames
from vger_jax.host.offline import DepthFusion, RenderedVideo, SingleViewDepth
from vger_jax.metrics.reconstruction import ReconstructionScore, reconstruction_error
from vger_jax.metrics.trajectory import normalized_frechet
from vger_jax.policy import make_policy, point_cloud_distance, rollout
from vger_jax.scenes.render import render_views
from vger_jax.scenes.scene import Scene, field_in_normalized_frame
from vger_jax.scenes.suite import get_scene
from vger_jax.udf import fit_udf

METHODS = {
    "single_smeared": "single view, smeared depth (monocular baseline)",
    "single_exact": "single view, exact depth",
    "fusion": "multi-view fusion of K rendered frames (VGER path, oracle video)",
}
GROUND_TRUTH = "ground_truth"  # the structure built from the ground-truth points themselves


@dataclasses.dataclass(frozen=True)
class BenchmarkSettings:
    """Rendering and scoring settings. Defaults: the full run; ``quick()``: the tests' run."""

    width: int = 256  # image width, pixels
    height: int = 192  # image height, pixels (4:3, as a phone photo)
    n_frames: int = 21  # frames of the synthetic video (Seva: 21 frames a sampling pass)
    k_frames: int = 10  # frames fused (paper: 10)
    reference_points: int = 50_000  # ground-truth surface samples
    max_points: int = 50_000  # each cloud is subsampled to this before ICP + Chamfer
    blur_sigma: float = 0.01  # monocular boundary smearing, fraction of the image width
    fusion_depth_noise: float = 0.0  # i.i.d. depth noise of the fusion, metres
    seed: int = 0

    @classmethod
    def quick(cls, **overrides) -> BenchmarkSettings:
        base = dict(width=64, height=48, reference_points=4000, max_points=4000)
        base.update(overrides)
        return cls(**base)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True, eq=False)
class SceneCase:
    """One scene's inputs: image (H, W, 3) uint8, video, ground truth (N, 3) metres and the
    Similarity that maps the ground truth to [-1, 1] (shared by every method)."""

    scene: Scene
    image: np.ndarray
    video: Video
    reference: np.ndarray
    similarity: Similarity


def prepare_case(scene: Scene | str, settings: BenchmarkSettings) -> SceneCase:
    """Renders the input view and the video and samples the ground truth of ``scene``."""
    scene = get_scene(scene) if isinstance(scene, str) else scene
    image = render_views(scene, scene.input_camera(settings.width, settings.height)).rgb[0]
    trajectory = scene.video_cameras(settings.n_frames, settings.width, settings.height)
    video = RenderedVideo(scene).generate(image, trajectory, seed=settings.seed)
    reference = scene.reference_points(settings.reference_points, seed=settings.seed)
    _, similarity = normalize_cloud(PointCloud(points=reference))
    return SceneCase(scene=scene, image=image, video=video, reference=reference, similarity=similarity)


def reconstruct(
    case: SceneCase, method: str, settings: BenchmarkSettings, k_frames: int | None = None
) -> Reconstruction:
    """The reconstruction of ``case`` by ``method`` (a key of ``METHODS``), confidence-filtered
    with its kind's default. ``k_frames`` overrides ``settings.k_frames`` for "fusion"."""
    scene = case.scene
    if method == "single_smeared":
        recon = SingleViewDepth(scene, blur_sigma=settings.blur_sigma).reconstruct(case.video)
    elif method == "single_exact":
        recon = SingleViewDepth.exact(scene).reconstruct(case.video)
    elif method == "fusion":
        k = settings.k_frames if k_frames is None else k_frames
        frames = subsample_frames(case.video, k)
        recon = DepthFusion(scene, depth_noise_std=settings.fusion_depth_noise, seed=settings.seed).reconstruct(frames)
    else:
        raise ValueError(f"unknown method {method!r}; valid methods: {', '.join(METHODS)}")
    return filter_by_confidence(recon)


def score(case: SceneCase, points: np.ndarray, settings: BenchmarkSettings) -> ReconstructionScore:
    """ICP-aligned Chamfer (normalised by the ground truth) of ``points`` (M, 3) metres."""
    return reconstruction_error(points, case.reference, max_points=settings.max_points, seed=settings.seed)


def sampling_floor(case: SceneCase, settings: BenchmarkSettings) -> ReconstructionScore:
    """The score of a second, independent sample of the true surface: the smallest Chamfer
    a perfect reconstruction gets at this sampling density (not 0)."""
    other = case.scene.reference_points(settings.reference_points, seed=settings.seed + 1)
    return score(case, other, settings)


# ------------------------------------------------------------------------------ trajectories


@dataclasses.dataclass(frozen=True)
class TrajectorySettings:
    """Policy rollouts, in the ground truth's normalised frame ([-1, 1] scene)."""

    steps: int = 1000  # Euler steps
    dt: float = 0.01  # time step (attractor gain 1, speed bound 1 normalised unit / time)
    goal_tolerance: float = 0.02  # normalised units
    starts_per_task: int = 4  # the scene's start plus jittered copies
    start_jitter: float = 0.03  # std of the jitter, normalised units
    min_start_clearance: float = 0.05  # jittered starts closer than this to the solid are redrawn
    seed: int = 0

    @classmethod
    def quick(cls, **overrides) -> TrajectorySettings:
        base: dict[str, Any] = dict(steps=300, starts_per_task=2, dt=0.02)
        base.update(overrides)
        return cls(**base)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def task_starts(case: SceneCase, settings: TrajectorySettings) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(starts (B, 3), goals (B, 3), task index (B,)) in normalised units: each task's start
    first, then jittered copies in free space, ``starts_per_task`` per task."""
    rng = np.random.default_rng(settings.seed)
    scene, sim = case.scene, case.similarity
    starts, goals, task = [], [], []
    for i in range(len(scene.starts)):
        s0 = sim.to_normalized(scene.starts[i])
        g = sim.to_normalized(scene.goals[i])
        picked = [s0]
        for _ in range(1000):
            if len(picked) == settings.starts_per_task:
                break
            s = s0 + rng.normal(0.0, settings.start_jitter, 3)
            clearance = scene.signed_distance(sim.to_world(s)[None])[0] / sim.scale
            if clearance > settings.min_start_clearance:
                picked.append(s)
        starts += picked
        goals += [g] * len(picked)
        task += [i] * len(picked)
    return np.asarray(starts, np.float32), np.asarray(goals, np.float32), np.asarray(task)


def rollout_field(field_n, starts: np.ndarray, goals: np.ndarray, settings: TrajectorySettings) -> np.ndarray:
    """Trajectories (B, T+1, 3) normalised units of the metric policy on ``field_n`` (a field
    of normalised points) from ``starts`` (B, 3) to ``goals`` (B, 3)."""
    out = []
    # One rollout call per distinct goal: a policy has one goal; the compiled program is reused.
    for g in np.unique(goals, axis=0):
        rows = np.nonzero(np.all(goals == g, axis=1))[0]
        policy = make_policy(field_n, jnp.asarray(g))
        r = rollout(
            policy,
            jnp.asarray(starts[rows]),
            steps=settings.steps,
            dt=settings.dt,
            goal_tolerance=settings.goal_tolerance,
        )
        out.append((rows, np.asarray(r.trajectories)))
    trajectories = np.empty((len(starts), settings.steps + 1, 3), np.float32)
    for rows, tr in out:
        trajectories[rows] = tr
    return trajectories


def trajectory_metrics(
    case: SceneCase,
    trajectories: np.ndarray,
    reference: np.ndarray,
    starts: np.ndarray,
    goals: np.ndarray,
    settings: TrajectorySettings,
) -> dict:
    """Per-start metrics of ``trajectories`` against the exact-geometry ``reference`` ones
    (both (B, T+1, 3) normalised): normalised DFD, reached, collided (true solid), success,
    clearance (normalised units)."""
    dfd = np.asarray(
        jax.jit(jax.vmap(normalized_frechet))(
            jnp.asarray(trajectories), jnp.asarray(reference), jnp.asarray(starts), jnp.asarray(goals)
        )
    )
    world = case.similarity.to_world(trajectories.reshape(-1, 3))
    signed = case.scene.signed_distance(world).reshape(trajectories.shape[:2]) / case.similarity.scale
    clearance = signed.min(axis=1)
    reached = np.linalg.norm(trajectories[:, -1] - goals, axis=1) <= settings.goal_tolerance * 1.0001
    collided = clearance < 0.0
    return {
        "normalized_dfd": dfd,
        "reached": reached,
        "collided": collided,
        "success": reached & ~collided,
        "clearance": clearance,
    }


def udf_field(case: SceneCase, points: np.ndarray, udf_config, *, source: str = "") -> tuple[object, dict]:
    """A UDF fitted (``vger_jax.udf.fit_udf``) to ``points`` (M, 3) metres, as a field of the
    ground truth's normalised frame, and the fit's report (timings, preprocessing)."""
    t0 = time.perf_counter()
    result = fit_udf(PointCloud(points=points, source=source), udf_config)
    report = dict(result.report)
    report["wall_s"] = time.perf_counter() - t0
    report["final_loss"] = [float(v) for v in result.history[-1]]
    return field_in_normalized_frame(result.udf, case.similarity), report


def cloud_field(case: SceneCase, points: np.ndarray, n_points: int, seed: int = 0):
    """The exact unsigned distance to ``n_points`` points drawn uniformly from ``points``
    (M, 3) metres, in the ground truth's normalised frame: what a perfect UDF fit to the
    same |P| points would be, so that reconstruction errors and UDF fitting errors can be
    told apart."""
    rng = np.random.default_rng(seed)
    if len(points) > n_points:
        points = points[np.sort(rng.choice(len(points), n_points, replace=False))]
    return point_cloud_distance(case.similarity.to_normalized(np.asarray(points, np.float64)).astype(np.float32))


def evaluate_trajectories(case: SceneCase, fields: dict, settings: TrajectorySettings) -> dict:
    """Rolls the policy out on every field of ``fields`` (label -> field of normalised
    points) and on the exact geometry, from the same starts. Returns {"starts" (B, 3),
    "goals" (B, 3), "task" (B,), "exact": {...}, label: {...}} where each {...} holds
    "trajectories" (B, T+1, 3) normalised and the per-start metrics of ``trajectory_metrics``."""
    starts, goals, task = task_starts(case, settings)
    exact_field = field_in_normalized_frame(case.scene.field, case.similarity)
    exact = rollout_field(exact_field, starts, goals, settings)
    out: dict[str, Any] = {"starts": starts, "goals": goals, "task": task}
    out["exact"] = {"trajectories": exact, **trajectory_metrics(case, exact, exact, starts, goals, settings)}
    for label, field_n in fields.items():
        t0 = time.perf_counter()
        tr = rollout_field(field_n, starts, goals, settings)
        out[label] = {
            "trajectories": tr,
            "rollout_s": time.perf_counter() - t0,
            **trajectory_metrics(case, tr, exact, starts, goals, settings),
        }
    return out
