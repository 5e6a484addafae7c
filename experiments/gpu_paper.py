"""GPU parts of the paper-recipe measurements: the UDF accuracy ablation and the trajectory
experiments at the paper's UDF recipe. No open3d here (the device has none): the clouds of
the trajectory experiments come as NPZ from ``experiments/make_paper_clouds.py``.

    python experiments/gpu_paper.py --out results/gpu_paper                      # both parts, full
    python experiments/gpu_paper.py --out /tmp/gp --quick                        # CPU smoke test
    python experiments/gpu_paper.py --out results/gpu_paper --parts ablation --budget-s 200

Functions for ``experiments/gpu_all.py``: ``part_udf_ablation(out_dir, quick)`` and
``part_paper_experiments(out_dir, quick)``; each writes JSON files into ``out_dir`` (one per
measurement, written as it finishes; a finished one is not redone when called again), never
raises for a failed measurement (it is recorded with its error), and returns a short dict
for the summary table.

**Fits.** Every fit is the paper's recipe (``UDFConfig.paper``: |P| = 10 000, |B_s| = 5000,
16 000 Adam steps at 3e-4 / 1e-4 / 5e-5 / 1e-5, SIREN 3 x 256, omega0 = 25, alpha_surf = 0.5,
alpha_eik = 0.1, sigma in [0.0025, 0.1], exact brute-force targets) run as
``jit(vmap(train))`` over a batch of configurations, as ``vger_jax.sweep`` does, with two
settings made array-valued here so that they share a compile: the read-out (|.| or linear:
the SIREN is built linear and |.| applied where the configuration's flag says) and the far
queries (both batches are drawn, the configuration's flag picks one; each equals
``sample_step``'s batch at far_fraction 0 or 0.25 exactly). Matmul precision stays static:
one compile per precision.

**Part 1, UDF ablation** (``part_udf_ablation``): read-out (abs, linear) x matmul precision
(highest, default = TF32 on an NVIDIA GPU) x far_fraction (0, 0.25) x 3 seeds on the default
cloud (``vger_jax/data/default_cloud.ply``: 10 000 points, where the issue measured held-out
MAE 0.0069). Per fit: held-out |f - d| on the training distribution and uniform in the box
(d: float64 cKDTree distance to the full cloud), per distance band; eikonal residual
mean |‖∇f‖ - 1| near the surface and in the box; false-obstacle rate (uniform box queries with
d >= 0.05 where f < d / 2) and missed-obstacle rate (near-surface queries with d <= 0.02
where f > d + 0.02); mean |f| on the points; and the policy on the field against the policy
on the exact distance to the full cloud (normalised DFD, reached rate, near-contact rate)
from 24 random start/goal pairs. ``ablation_summary.json`` names the winning setting by each
criterion.

**Part 2, experiments** (``part_paper_experiments``): for each scene, seed and structure
(ground truth, fusion = VGER, smeared single view = DA-V2 stand-in; optionally the VGGT and
DUSt3R stand-ins) a fit at the recipe; the metric policy rolled out from the scene's jittered
starts on each structure's UDF, on the exact distance to its |P| points ("cloud"), and on the
exact geometry; DFD / |start - goal| against the exact-geometry rollouts and against the
rollouts on the ground-truth structure's UDF of the same seed (the paper's protocol), success
and collision against the true solid. One JSON per (scene, seed); ``trajectories_paper.json``
and ``.md`` aggregate them over seeds with bootstrap 95 % intervals, the paper's Table 2 beside.
Runs are ordered seed-major and stop before a chunk that would overrun ``budget_s`` (what did
not run is listed as such); calling again continues.

Everything is SYNTHETIC (see ``_common.SYNTHETIC_BANNER``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
import traceback
from pathlib import Path
from types import SimpleNamespace

sys.path.insert(0, str(Path(__file__).resolve().parent))

import vger_jax  # noqa: E402,F401  (sets XLA flags before jax starts)

# isort: split

import numpy as np  # noqa: E402

from _paper import PAPER_DFD, PAPER_DFD_ROW_OF, bootstrap_mean_ci, fmt_ci, paper_cell  # noqa: E402

HERE = Path(__file__).resolve().parent
DEFAULT_CLOUDS = HERE / "data" / "paper_clouds"
FAR_FRACTION = 0.25  # the project's far-query share (not in the paper)
READOUTS = ("abs", "linear")
PRECISIONS = ("highest", "default")
FARS = (0.0, FAR_FRACTION)
SEEDS = (0, 1, 2)
BANDS = (0.0, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, math.inf)  # true-distance bands, normalised units
FALSE_D, MISSED_D, MISSED_SLACK = 0.05, 0.02, 0.02  # the field-trust metrics' thresholds
CONTACT = 0.01  # near-contact: the rollout came within this of a point of the full cloud (normalised)
# Part 2 starts no chunk (2 scenes x 3 structures = 6 fits, ~1.3 min on an H100) after this many
# seconds unless told otherwise (GPU_PAPER_BUDGET_S); a later call continues where it stopped.
DEFAULT_PAPER_BUDGET_S = float(os.environ.get("GPU_PAPER_BUDGET_S", "120"))
SYNTHETIC_NOTE = (
    "SYNTHETIC: scenes rendered from known geometry, reconstructions from exact depth with "
    "error models; not results of Seva, DUSt3R, VGGT or DepthAnything-V2."
)


# ============================================================================ fitting


def recipe(quick: bool, **overrides):
    """The paper's UDF recipe (``UDFConfig.paper``) or its CPU smoke-test miniature."""
    from vger_jax.udf import UDFConfig

    base = dict(nn_backend="brute")
    if quick:
        base.update(n_points=300, surface_batch=150, width=32, steps=24, steps_per_chunk=24)
    base.update(overrides)
    return UDFConfig.paper(**base)


@dataclasses.dataclass(frozen=True, eq=False)
class FitJob:
    """One fit: points (N, 3) float32 already normalised by the cloud's own Similarity
    (center (3,), scale), the seed and the two array-valued settings."""

    label: str
    points: np.ndarray
    center: np.ndarray
    scale: float
    seed: int
    output: str = "abs"
    far_fraction: float = 0.0


class _Readout:
    """A linear-output SIREN module seen through the |.| read-out where ``use_abs`` (traced)."""

    def __init__(self, module, use_abs):
        self.module, self.use_abs = module, use_abs

    def apply(self, variables, x):
        import jax.numpy as jnp

        r = self.module.apply(variables, x)
        return jnp.where(self.use_abs, jnp.abs(r), r)


_FIT_FNS: dict = {}
_COMPILED: dict = {}


def fit_function(template):
    """``jit(vmap(train))``: (points (C, N, 3), hyper, use_abs (C,), use_far (C,)) ->
    (params (C, ...), losses (C, T, 4)). One per template (its static settings)."""
    key = json.dumps(
        {k: v for k, v in template.to_dict().items() if k not in ("seed", "far_fraction", "output")}, sort_keys=True
    )
    if key in _FIT_FNS:
        return _FIT_FNS[key]
    import jax
    import jax.numpy as jnp
    import optax

    from vger_jax.sweep.udf import piecewise_constant
    from vger_jax.udf.sampling import sample_step, stream_keys
    from vger_jax.udf.siren import Siren
    from vger_jax.udf.targets import nearest_distance_brute
    from vger_jax.udf.train import TrainState, make_train_step

    total, boundaries = template.total_steps, template.lr_boundaries
    sampling = dict(
        surface_batch=template.surface_batch,
        steps_per_epoch=template.steps_per_epoch,
        queries_per_point=template.queries_per_point,
    )

    def train(points, hyper, use_abs, use_far):
        key_init, key_surface, key_noise = stream_keys(hyper.seed)
        module = Siren(
            hidden_layers=template.hidden_layers,
            width=template.width,
            omega0=hyper.omega0,
            output="linear",
            precision=template.matmul_precision,
        )
        params = module.init(key_init, jnp.zeros((1, 3), jnp.float32))["params"]
        optimizer = optax.adam(piecewise_constant(hyper.learning_rates, boundaries))
        state = TrainState(step=jnp.zeros((), jnp.int32), params=params, opt_state=optimizer.init(params))
        step = make_train_step(_Readout(module, use_abs), optimizer, hyper)
        kw = dict(sigma_min=hyper.sigma_min, sigma_max=hyper.sigma_max, box_margin=hyper.box_margin, **sampling)

        def body(state, t):
            near = sample_step(points, t, key_surface, key_noise, far_fraction=0.0, **kw)
            far = sample_step(points, t, key_surface, key_noise, far_fraction=FAR_FRACTION, **kw)
            queries = jnp.where(use_far, far.queries, near.queries)
            targets = nearest_distance_brute(queries, points)
            return step(state, (near.surface, queries, targets))

        state, losses = jax.lax.scan(body, state, jnp.arange(total, dtype=jnp.int32))
        return state.params, losses

    fn = jax.jit(jax.vmap(train))
    _FIT_FNS[key] = fn
    return fn


def run_fits(jobs: list[FitJob], template) -> dict:
    """Fits ``jobs`` (same |P|) in one vmapped call. Returns {"udfs": [UDF], "losses": (C, T, 4),
    "compile_s", "run_s", "finite": [bool]}; each UDF is a ``vger_jax.udf.UDF`` in the cloud's
    own frame with its job's read-out and the template's precision."""
    import jax
    import jax.numpy as jnp

    from vger_jax.sweep.engine import timed_call
    from vger_jax.sweep.udf import UDFHyper
    from vger_jax.udf import UDF

    sizes = {len(j.points) for j in jobs}
    if len(sizes) != 1:
        raise ValueError(f"jobs of one call must have one |P|, got {sorted(sizes)}")
    configs = [template.replace(seed=j.seed, output=j.output, far_fraction=j.far_fraction) for j in jobs]
    hyper = UDFHyper(*(np.stack(v) for v in zip(*(UDFHyper.of(c) for c in configs))))
    points = np.stack([j.points for j in jobs]).astype(np.float32)
    use_abs = np.asarray([j.output == "abs" for j in jobs])
    use_far = np.asarray([j.far_fraction > 0 for j in jobs])
    if any(j.far_fraction not in (0.0, FAR_FRACTION) for j in jobs):
        raise ValueError(f"far_fraction must be 0 or {FAR_FRACTION} here")
    fn = fit_function(template)
    key = (id(fn), points.shape)
    if key in _COMPILED:  # a later chunk of the same shapes: no second compile
        fn, compile_s = _COMPILED[key], 0.0
        t0 = time.perf_counter()
        params, losses = jax.device_get(jax.block_until_ready(fn(points, hyper, use_abs, use_far)))
        run_s = time.perf_counter() - t0
    else:
        t0 = time.perf_counter()
        compiled = fn.lower(points, hyper, use_abs, use_far).compile()
        compile_s = time.perf_counter() - t0
        _COMPILED[key] = compiled
        (params, losses), _, run_s = timed_call(compiled, points, hyper, use_abs, use_far)
    udfs = []
    for i, job in enumerate(jobs):
        p = jax.tree_util.tree_map(lambda a, i=i: jnp.asarray(a[i]), params)
        # One canonical config per read-out: the UDF's config is static pytree data, so fields
        # that differ only in seed or far queries then share every compiled evaluation/rollout.
        canonical = template.replace(seed=0, far_fraction=0.0, output=job.output)
        udfs.append(
            UDF(
                params=p,
                center=jnp.asarray(job.center, jnp.float32),
                scale=jnp.asarray(job.scale, jnp.float32),
                config=canonical,
            )
        )
    losses = np.asarray(losses)
    finite = [bool(np.all(np.isfinite(losses[i]))) for i in range(len(jobs))]
    return {"udfs": udfs, "losses": losses, "compile_s": compile_s, "run_s": run_s, "finite": finite}


def loss_summary(losses: np.ndarray, every: int = 1000) -> dict:
    """Last-step losses and a thinned curve (loss, fit, surf, eik), for the JSON."""
    bad = ~np.all(np.isfinite(losses), axis=1)
    return {
        "final": {k: float(v) for k, v in zip(("loss", "fit", "surf", "eik"), losses[-1])},
        "first_nonfinite_step": int(np.argmax(bad)) if bad.any() else None,
        "curve_every": every,
        "curve": losses[::every].tolist(),
    }


# ============================================================================ field metrics


def _values_and_grads(udf, x: np.ndarray, batch: int = 8192) -> tuple[np.ndarray, np.ndarray]:
    """f (Q,) and |∇f| (Q,) of ``udf.normalized`` at normalised points x (Q, 3)."""
    import jax
    import jax.numpy as jnp

    fn = _VG.get(id(type(udf)))
    if fn is None:
        fn = jax.jit(lambda u, q: jax.vmap(jax.value_and_grad(lambda p: u.normalized(p)))(q))
        _VG[id(type(udf))] = fn
    f, g = [], []
    for i in range(0, len(x), batch):
        chunk = x[i : i + batch]
        pad = batch - len(chunk)
        padded = np.concatenate([chunk, np.repeat(chunk[:1], pad, 0)]) if pad else chunk
        fi, gi = fn(udf, jnp.asarray(padded, jnp.float32))
        f.append(np.asarray(fi)[: len(chunk)])
        g.append(np.linalg.norm(np.asarray(gi, np.float64), axis=-1)[: len(chunk)])
    return np.concatenate(f).astype(np.float64), np.concatenate(g)


_VG: dict = {}


def band_errors(f: np.ndarray, d: np.ndarray) -> dict:
    """Mean |f - d| (and count) per band of true distance d (``BANDS``)."""
    out = {}
    for lo, hi in zip(BANDS[:-1], BANDS[1:]):
        m = (d >= lo) & (d < hi)
        name = f"{lo:g}<=d<{hi:g}" if math.isfinite(hi) else f"d>={lo:g}"
        out[name] = {"count": int(m.sum()), "mae": float(np.mean(np.abs(f[m] - d[m]))) if m.any() else None}
    return out


def field_metrics(udf, points_n: np.ndarray, held: dict) -> dict:
    """Accuracy and trust metrics of a fitted UDF (normalised frame) on held-out queries
    ``held`` = {"near": (Q, 3), "d_near": (Q,), "box": (Q, 3), "d_box": (Q,)} (d: float64 KD-tree
    distance to the full cloud)."""
    f_near, g_near = _values_and_grads(udf, held["near"])
    f_box, g_box = _values_and_grads(udf, held["box"])
    f_surf, _ = _values_and_grads(udf, points_n[: min(len(points_n), 20_000)])
    d_near, d_box = held["d_near"], held["d_box"]
    far = d_box >= FALSE_D
    close = d_near <= MISSED_D
    return {
        "mae_training_distribution": float(np.mean(np.abs(f_near - d_near))),
        "mae_uniform_box": float(np.mean(np.abs(f_box - d_box))),
        "p90_training_distribution": float(np.quantile(np.abs(f_near - d_near), 0.9)),
        "bands_training_distribution": band_errors(f_near, d_near),
        "bands_uniform_box": band_errors(f_box, d_box),
        "eikonal_abs_near": float(np.mean(np.abs(g_near - 1.0))),
        "eikonal_abs_box": float(np.mean(np.abs(g_box - 1.0))),
        "false_obstacle_rate": float(np.mean(f_box[far] < d_box[far] / 2.0)) if far.any() else None,
        "false_obstacle_queries": int(far.sum()),
        "missed_obstacle_rate": float(np.mean(f_near[close] > d_near[close] + MISSED_SLACK)) if close.any() else None,
        "missed_obstacle_queries": int(close.sum()),
        "surface_mean_abs_f": float(np.mean(np.abs(f_surf))),
        "min_f_box": float(np.min(f_box)),
        "negative_f_rate_box": float(np.mean(f_box < 0)),
    }


def held_out(points_n: np.ndarray, n: int, seed: int = 12345) -> dict:
    """``vger_jax.sweep.udf.heldout_queries`` (the same draws as ``udf_accuracy``) in float64."""
    from vger_jax.sweep.udf import HeldOut, heldout_queries

    q_near, d_near, q_box, d_box = heldout_queries(points_n, HeldOut(n_queries=n, seed=seed))
    from scipy.spatial import cKDTree

    tree = cKDTree(np.asarray(points_n, np.float64))
    return {
        "near": q_near,
        "d_near": tree.query(q_near.astype(np.float64), k=1, workers=-1)[0],
        "box": q_box,
        "d_box": tree.query(q_box.astype(np.float64), k=1, workers=-1)[0],
    }


# ============================================================================ rollouts


_ROLL: dict = {}


def rollout_pairs(field, starts: np.ndarray, goals: np.ndarray, steps: int, dt: float, tol: float) -> np.ndarray:
    """Trajectories (B, T+1, 3) of the metric policy (paper k, beta, eps; goal attractor) on
    ``field`` from starts (B, 3) to goals (B, 3), one goal per start, in one jitted call."""
    import jax
    import jax.numpy as jnp

    from vger_jax.policy import make_policy, rollout

    key = (steps, dt, tol)
    if key not in _ROLL:

        def run(fld, s, g):
            one = lambda si, gi: rollout(
                make_policy(fld, gi), si[None], steps=steps, dt=dt, goal_tolerance=tol
            ).trajectories[0]
            return jax.vmap(one)(s, g)

        _ROLL[key] = jax.jit(run)
    return np.asarray(_ROLL[key](field, jnp.asarray(starts, jnp.float32), jnp.asarray(goals, jnp.float32)))


def normalized_dfd(a: np.ndarray, b: np.ndarray, starts: np.ndarray, goals: np.ndarray) -> np.ndarray:
    import jax
    import jax.numpy as jnp

    from vger_jax.metrics.trajectory import normalized_frechet

    fn = _ROLL.get("dfd")
    if fn is None:
        fn = _ROLL["dfd"] = jax.jit(jax.vmap(normalized_frechet))
    return np.asarray(fn(jnp.asarray(a), jnp.asarray(b), jnp.asarray(starts), jnp.asarray(goals)))


# ============================================================================ part 1


def _write(path: Path, payload: dict) -> None:
    from vger_jax.storage import atomic_write_json

    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(path, payload)


def _write_text(path: Path, text: str) -> None:
    from vger_jax.storage import atomic_write_text

    atomic_write_text(path, text)


def _provenance() -> dict:
    import jax

    from _common import git_commit

    d = jax.devices()[0]
    return {
        "device": str(d),
        "device_kind": getattr(d, "device_kind", ""),
        "backend": jax.default_backend(),
        "jax": jax.__version__,
        "commit": git_commit(),
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
    }


def ablation_tasks(points_n: np.ndarray, n_pairs: int, seed: int = 7) -> tuple[np.ndarray, np.ndarray]:
    """Start/goal pairs (normalised) in [-0.9, 0.9]³ at least 0.05 from the cloud, goals at least
    0.8 from their start (rejection sampling with a fixed seed)."""
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(seed)
    tree = cKDTree(points_n)
    starts, goals = [], []
    while len(starts) < n_pairs:
        s, g = rng.uniform(-0.9, 0.9, (2, 3))
        if min(tree.query(s)[0], tree.query(g)[0]) >= 0.05 and np.linalg.norm(s - g) >= 0.8:
            starts.append(s)
            goals.append(g)
    return np.asarray(starts, np.float32), np.asarray(goals, np.float32)


def part_udf_ablation(
    out_dir, quick: bool = False, *, seeds=SEEDS, precisions=PRECISIONS, budget_s: float | None = None
) -> dict:
    """Part 1 (see the module docstring). Writes ``out_dir/udf_ablation/<precision>.json`` per
    precision group (12 fits: read-out x far x seeds) and ``ablation_summary.json``; returns the
    summary's short form."""
    from vger_jax.cloud import load_cloud, prepare_cloud
    from vger_jax.cloud.io import default_cloud_path
    from vger_jax.evaluation.scene_suite import TrajectorySettings
    from vger_jax.policy import point_cloud_distance

    t_start = time.perf_counter()
    out = Path(out_dir) / "udf_ablation"
    out.mkdir(parents=True, exist_ok=True)
    template0 = recipe(quick)
    traj = TrajectorySettings.quick() if quick else TrajectorySettings()
    n_held = 2000 if quick else 20_000
    n_pairs = 6 if quick else 24
    cloud = load_cloud(default_cloud_path())
    prepared = {}
    for s in seeds:
        pc, sim, _ = prepare_cloud(cloud, n_points=template0.n_points, seed=s)
        prepared[s] = (np.asarray(pc.points, np.float32), sim)
    # The full cloud in the normalised frame (the frame does not depend on the seed).
    full_n = np.asarray(prepared[seeds[0]][1].to_normalized(np.asarray(cloud.points, np.float64)), np.float64)
    held = held_out(full_n, n_held)
    starts, goals = ablation_tasks(full_n, n_pairs)
    exact_field = point_cloud_distance(full_n.astype(np.float32))
    exact_tr = rollout_pairs(exact_field, starts, goals, traj.steps, traj.dt, traj.goal_tolerance)
    from scipy.spatial import cKDTree

    tree = cKDTree(full_n)

    def policy_metrics(tr):
        dfd = normalized_dfd(tr, exact_tr, starts, goals)
        clearance = tree.query(tr.reshape(-1, 3).astype(np.float64), k=1, workers=-1)[0].reshape(tr.shape[:2]).min(1)
        reached = np.linalg.norm(tr[:, -1] - goals, axis=1) <= traj.goal_tolerance * 1.0001
        return {
            "normalized_dfd_mean": float(np.mean(dfd)),
            "normalized_dfd": dfd.tolist(),
            "reached_rate": float(np.mean(reached)),
            "contact_rate": float(np.mean(clearance < CONTACT)),
            "min_clearance": float(clearance.min()),
        }

    exact_metrics = policy_metrics(exact_tr)
    groups = {}
    for precision in precisions:
        path = out / f"{precision}.json"
        if path.exists():
            groups[precision] = json.loads(path.read_text())
            continue
        if budget_s is not None and time.perf_counter() - t_start > budget_s:
            groups[precision] = {"status": "not run", "reason": f"time budget {budget_s:.0f} s spent"}
            continue
        template = template0.replace(matmul_precision=precision)
        jobs = [
            FitJob(
                f"{r}/{precision}/far{f:g}/seed{s}",
                prepared[s][0],
                prepared[s][1].center,
                prepared[s][1].scale,
                s,
                r,
                f,
            )
            for r in READOUTS
            for f in FARS
            for s in seeds
        ]
        payload = {
            "experiment": "udf_ablation",
            "synthetic_cloud": True,
            "precision": precision,
            "recipe": template.to_dict(),
            "steps": template.total_steps,
            "cloud": "vger_jax/data/default_cloud.ply (synthetic tabletop, 10 000 points)",
            "held_out_queries": n_held,
            "policy_pairs": n_pairs,
            "trajectory_settings": traj.to_dict(),
            "exact_policy": exact_metrics,
            "provenance": _provenance(),
            "runs": {},
        }
        try:
            fits = run_fits(jobs, template)
            payload.update(
                status="ok",
                compile_s=fits["compile_s"],
                run_s=fits["run_s"],
                fits_vmapped=len(jobs),
                steps_per_s_per_fit=template.total_steps / fits["run_s"] * len(jobs),
            )
            for job, udf, losses, finite in zip(jobs, fits["udfs"], fits["losses"], fits["finite"]):
                row = {
                    "readout": job.output,
                    "precision": precision,
                    "far_fraction": job.far_fraction,
                    "seed": job.seed,
                    "finite": finite,
                    "losses": loss_summary(losses),
                }
                try:
                    if not finite:
                        raise FloatingPointError("non-finite loss (diverged)")
                    import jax.numpy as jnp

                    from vger_jax.udf import UDF

                    unit = UDF(
                        params=udf.params,
                        center=jnp.zeros(3, jnp.float32),
                        scale=jnp.ones((), jnp.float32),
                        config=udf.config,
                    )  # the cloud's normalised frame itself
                    row.update(field_metrics(unit, job.points, held))
                    row["policy"] = policy_metrics(
                        rollout_pairs(unit, starts, goals, traj.steps, traj.dt, traj.goal_tolerance)
                    )
                    row["status"] = "ok"
                except Exception as err:  # one bad field must not lose the others
                    row.update(status="failed", error=f"{type(err).__name__}: {err}")
                payload["runs"][job.label] = row
        except Exception as err:
            payload.update(status="failed", error=f"{type(err).__name__}: {err}", traceback=traceback.format_exc())
        payload["wall_s"] = time.perf_counter() - t_start
        _write(path, payload)
        groups[precision] = payload
    summary = summarize_ablation(groups)
    summary["wall_s"] = time.perf_counter() - t_start
    _write(out / "ablation_summary.json", summary)
    _write_text(out / "ablation_summary.md", ablation_markdown(summary))
    return {
        "part": "udf_ablation",
        "status": summary["status"],
        "winners": summary.get("winners"),
        "best_mae_training_distribution": summary.get("best_mae_training_distribution"),
        "json": str(out / "ablation_summary.json"),
        "wall_s": summary["wall_s"],
    }


ABLATION_CRITERIA = {  # metric -> direction; "winner" = best mean over seeds
    "mae_training_distribution": "min",
    "mae_uniform_box": "min",
    "eikonal_abs_near": "min",
    "eikonal_abs_box": "min",
    "false_obstacle_rate": "min",
    "missed_obstacle_rate": "min",
    "policy.normalized_dfd_mean": "min",
    "policy.reached_rate": "max",
}
TARGETS = {"mae_training_distribution": 0.005, "mae_uniform_box": 0.01}  # the goals


def _get(row: dict, name: str):
    for part in name.split("."):
        if not isinstance(row, dict) or part not in row:
            return None
        row = row[part]
    return row


def summarize_ablation(groups: dict) -> dict:
    """Per setting (read-out, precision, far) the mean over seeds and bootstrap 95 % interval
    of every criterion; the winner of each; which settings meet the issue's MAE targets."""
    cells: dict = {}
    for payload in groups.values():
        for row in (payload.get("runs") or {}).values():
            key = f"{row['readout']}/{row['precision']}/far{row['far_fraction']:g}"
            cells.setdefault(key, []).append(row)
    table = {}
    for key, rows in sorted(cells.items()):
        ok = [r for r in rows if r.get("status") == "ok"]
        entry = {
            "seeds_ok": len(ok),
            "seeds": len(rows),
            "failures": [r.get("error") for r in rows if r.get("status") != "ok"],
        }
        for crit in ABLATION_CRITERIA:
            entry[crit] = bootstrap_mean_ci([[v] for v in (_get(r, crit) for r in ok) if v is not None])
        bands = {}
        for kind in ("bands_training_distribution", "bands_uniform_box"):
            names = list((ok[0][kind] if ok else {}).keys())
            bands[kind] = {n: _mean([r[kind][n]["mae"] for r in ok]) for n in names}
        entry["bands"] = bands
        entry["meets_targets"] = all(entry[m]["mean"] is not None and entry[m]["mean"] <= t for m, t in TARGETS.items())
        table[key] = entry
    winners = {}
    for crit, direction in ABLATION_CRITERIA.items():
        scored = [(v[crit]["mean"], k) for k, v in table.items() if v[crit]["mean"] is not None]
        if scored:
            winners[crit] = (min if direction == "min" else max)(scored)[1]
    statuses = {p: g.get("status", "?") for p, g in groups.items()}
    best = (
        min(
            (v["mae_training_distribution"]["mean"], k)
            for k, v in table.items()
            if v["mae_training_distribution"]["mean"] is not None
        )
        if table
        else None
    )
    return {
        "experiment": "udf_ablation_summary",
        "status": "ok" if all(s == "ok" for s in statuses.values()) else str(statuses),
        "groups": statuses,
        "settings": table,
        "winners": winners,
        "targets": TARGETS,
        "meeting_targets": [k for k, v in table.items() if v["meets_targets"]],
        "best_mae_training_distribution": {"setting": best[1], "mae": best[0]} if best else None,
        "timings": {
            p: {
                "compile_s": g.get("compile_s"),
                "run_s": g.get("run_s"),
                "steps_per_s_per_fit": g.get("steps_per_s_per_fit"),
            }
            for p, g in groups.items()
        },
        "provenance": next((g.get("provenance") for g in groups.values() if g.get("provenance")), None),
        "exact_policy": next((g.get("exact_policy") for g in groups.values() if g.get("exact_policy")), None),
    }


def _mean(values):
    v = [x for x in values if x is not None]
    return float(np.mean(v)) if v else None


def ablation_markdown(summary: dict) -> str:
    crits = list(ABLATION_CRITERIA)
    head = "| read-out / precision / far | " + " | ".join(crits) + " | meets targets |"
    lines = [
        "# UDF ablation at the paper recipe (mean over seeds [bootstrap 95 % interval])\n",
        f"Provenance: {summary.get('provenance')}. Targets: {summary['targets']}.\n",
        head,
        "|" + "---|" * (len(crits) + 2),
    ]
    for key, e in summary["settings"].items():
        cells = [fmt_ci(e[c], 4) + (" **best**" if summary["winners"].get(c) == key else "") for c in crits]
        lines.append(
            f"| {key} ({e['seeds_ok']}/{e['seeds']}) | "
            + " | ".join(cells)
            + f" | {'yes' if e['meets_targets'] else 'no'} |"
        )
    lines.append("\nWinners: " + ", ".join(f"{c}: {k}" for c, k in summary["winners"].items()))
    lines.append("\nMAE per band of true distance (training distribution; uniform box), mean over seeds:\n")
    for key, e in summary["settings"].items():
        tr = ", ".join(f"{n} {v:.4f}" for n, v in e["bands"]["bands_training_distribution"].items() if v is not None)
        bx = ", ".join(f"{n} {v:.4f}" for n, v in e["bands"]["bands_uniform_box"].items() if v is not None)
        lines.append(f"* {key}: {tr}; box: {bx}")
    return "\n".join(lines) + "\n"


# ============================================================================ part 2


def _case(scene_name: str, arrays: dict, seed: int):
    from vger_jax.cloud import Similarity
    from vger_jax.scenes import get_scene

    sim = Similarity(center=arrays[f"s{seed}/gt_center"], scale=float(arrays[f"s{seed}/gt_scale"]))
    return SimpleNamespace(scene=get_scene(scene_name), similarity=sim)


def part_paper_experiments(
    out_dir,
    quick: bool = False,
    *,
    clouds_dir: str | Path | None = None,
    scenes=None,
    structures=None,
    seeds=None,
    budget_s: float | None = DEFAULT_PAPER_BUDGET_S,
    chunk_scenes: int = 2,
    precision: str = "highest",
    far_fraction: float = FAR_FRACTION,
    output: str = "abs",
) -> dict:
    """Part 2 (see the module docstring). ``clouds_dir``: NPZ of ``make_paper_clouds.py``
    (default ``experiments/data/paper_clouds``; in ``quick`` mode the tiny clouds are made
    here if open3d is importable, else the committed ones are subsampled). Writes
    ``out_dir/paper/trajectories_<scene>_s<seed>.json``, ``trajectories_paper.json`` and ``.md``."""
    from vger_jax.evaluation import scene_suite as bench

    t_start = time.perf_counter()
    out = Path(out_dir) / "paper"
    out.mkdir(parents=True, exist_ok=True)
    clouds_dir = Path(clouds_dir) if clouds_dir else DEFAULT_CLOUDS
    template = recipe(quick, matmul_precision=precision)
    traj = bench.TrajectorySettings.quick() if quick else bench.TrajectorySettings()
    data = _load_clouds(clouds_dir, scenes, quick, template.n_points)
    if not data:
        summary = {
            "status": "failed",
            "error": f"no paper-cloud NPZ in {clouds_dir} (run experiments/make_paper_clouds.py)",
        }
        _write(out / "trajectories_paper.json", summary)
        return {"part": "paper_experiments", **summary}
    any_meta = next(iter(data.values()))[1]
    structures = list(structures or any_meta["structures"])
    if "ground_truth" not in structures:
        structures.insert(0, "ground_truth")
    seeds = list(seeds if seeds is not None else any_meta["seeds"])
    if quick:
        seeds = seeds[:2]
    # seed-major: every scene once before any scene twice
    units = [(s, name) for s in seeds for name in data]
    chunks = [units[i : i + chunk_scenes] for i in range(0, len(units), chunk_scenes)]
    done, skipped, failed = [], [], []
    last_chunk_s = None
    for chunk in chunks:
        todo = [(s, n) for s, n in chunk if not (out / f"trajectories_{n}_s{s}.json").exists()]
        done += [(s, n) for s, n in chunk if (s, n) not in todo]
        if not todo:
            continue
        elapsed = time.perf_counter() - t_start
        if budget_s is not None and last_chunk_s is not None and elapsed + last_chunk_s > budget_s:
            skipped += todo
            continue
        t_chunk = time.perf_counter()
        try:
            jobs, where = [], []
            for s, n in todo:
                arrays = data[n][0]
                for m in structures:
                    key = f"s{s}/{m}"
                    if f"{key}/points" not in arrays:
                        raise KeyError(
                            f"{clouds_dir / (n + '.npz')}: no {key} (structures there: {data[n][1]['structures']})"
                        )
                    jobs.append(
                        FitJob(
                            f"{n}/{m}/seed{s}",
                            _subsample(arrays[f"{key}/points"], template.n_points, s),
                            arrays[f"{key}/center"],
                            float(arrays[f"{key}/scale"]),
                            s,
                            output,
                            far_fraction,
                        )
                    )
                    where.append((s, n, m))
            by_size: dict = {}
            for i, j in enumerate(jobs):
                by_size.setdefault(len(j.points), []).append(i)
            udfs, fit_info = [None] * len(jobs), [None] * len(jobs)
            for idx in by_size.values():
                fits = run_fits([jobs[i] for i in idx], template)
                for k, i in enumerate(idx):
                    udfs[i] = fits["udfs"][k]
                    fit_info[i] = {
                        "finite": fits["finite"][k],
                        "losses": loss_summary(fits["losses"][k]),
                        "compile_s": fits["compile_s"],
                        "run_s": fits["run_s"],
                        "fits_vmapped": len(idx),
                        "n_points": len(jobs[i].points),
                    }
            for s, n in todo:
                rows = {m: (udfs[i], fit_info[i], jobs[i]) for i, (si, ni, m) in enumerate(where) if (si, ni) == (s, n)}
                payload = _scene_rollouts(n, s, data[n][0], rows, traj, template)
                payload["fit_wall_s_chunk"] = time.perf_counter() - t_chunk
                _write(out / f"trajectories_{n}_s{s}.json", payload)
                done.append((s, n))
        except Exception as err:
            for s, n in todo:
                failed.append({"scene": n, "seed": s, "error": f"{type(err).__name__}: {err}"})
            _write(
                out / f"failed_chunk_{todo[0][1]}_s{todo[0][0]}.json",
                {"units": todo, "error": f"{type(err).__name__}: {err}", "traceback": traceback.format_exc()},
            )
        last_chunk_s = time.perf_counter() - t_chunk
    summary = summarize_paper(out, structures)
    summary.update(
        not_run=[{"scene": n, "seed": s, "reason": f"time budget {budget_s} s"} for s, n in skipped],
        failed=failed,
        wall_s=time.perf_counter() - t_start,
        recipe=template.replace(far_fraction=far_fraction, output=output).to_dict(),
    )
    _write(out / "trajectories_paper.json", summary)
    _write_text(out / "trajectories_paper.md", paper_markdown(summary))
    return {
        "part": "paper_experiments",
        "status": "ok" if not failed and not skipped else "partial",
        "units_done": len(done),
        "units_not_run": len(skipped),
        "units_failed": len(failed),
        "json": str(out / "trajectories_paper.json"),
        "wall_s": summary["wall_s"],
    }


def _subsample(points: np.ndarray, n: int, seed: int) -> np.ndarray:
    if len(points) <= n:
        return points
    rng = np.random.default_rng(seed)
    return points[np.sort(rng.choice(len(points), n, replace=False))]


def _load_clouds(clouds_dir: Path, scenes, quick: bool, n_points: int) -> dict:
    """{scene: (arrays, meta)} from the NPZ files (in ``quick`` mode: two scenes at most)."""
    from make_paper_clouds import load_scene

    files = sorted(clouds_dir.glob("*.npz")) if clouds_dir.exists() else []
    out = {}
    for f in files:
        if scenes and f.stem not in scenes:
            continue
        out[f.stem] = load_scene(f)
        if quick and len(out) == 2:
            break
    return out


def _scene_rollouts(name: str, seed: int, arrays: dict, rows: dict, traj, template) -> dict:
    """Rollouts and metrics of one (scene, seed): rows = {structure: (UDF, fit info, FitJob)}."""
    from vger_jax.evaluation import scene_suite as bench
    from vger_jax.policy import point_cloud_distance
    from vger_jax.scenes.scene import field_in_normalized_frame

    case = _case(name, arrays, seed)
    settings = dataclasses.replace(traj, seed=seed)
    starts, goals, task = bench.task_starts(case, settings)
    roll = lambda field: rollout_pairs(field, starts, goals, settings.steps, settings.dt, settings.goal_tolerance)
    exact_tr = roll(field_in_normalized_frame(case.scene.field, case.similarity))
    trajectories = {"exact": exact_tr}
    fields = {}
    for m, (udf, info, job) in rows.items():
        entry = {"fit": info}
        try:
            if not info["finite"]:
                raise FloatingPointError("the fit diverged (non-finite loss)")
            trajectories[f"{m}/udf"] = roll(field_in_normalized_frame(udf, case.similarity))
        except Exception as err:
            entry["udf_error"] = f"{type(err).__name__}: {err}"
        world = job.points.astype(np.float64) * job.scale + np.asarray(job.center, np.float64)
        cloud_n = case.similarity.to_normalized(world).astype(np.float32)
        trajectories[f"{m}/cloud"] = roll(point_cloud_distance(cloud_n))
        fields[m] = entry
    gt = trajectories.get("ground_truth/udf")
    result = {
        "experiment": "paper_trajectories",
        "synthetic": True,
        "note": SYNTHETIC_NOTE,
        "scene": name,
        "seed": seed,
        "tasks": list(case.scene.task_names),
        "task_of_start": task.tolist(),
        "n_starts": int(len(starts)),
        "trajectory_settings": settings.to_dict(),
        "recipe": template.to_dict(),
        "provenance": _provenance(),
        "fields": {},
        "structures": fields,
    }
    for label, tr in trajectories.items():
        met = bench.trajectory_metrics(case, tr, exact_tr, starts, goals, settings)
        row = {
            "dfd_vs_exact": met["normalized_dfd"].tolist(),
            "success": met["success"].tolist(),
            "collided": met["collided"].tolist(),
            "reached": met["reached"].tolist(),
            "min_clearance": float(met["clearance"].min()),
        }
        if gt is not None:
            row["dfd_vs_ground_truth_udf"] = normalized_dfd(tr, gt, starts, goals).tolist()
        result["fields"][label] = row
    return result


def summarize_paper(out: Path, structures) -> dict:
    """Aggregates ``trajectories_<scene>_s<seed>.json`` over seeds: per scene and field label,
    mean and bootstrap 95 % interval (seeds, then starts) of the normalised DFD against the
    exact geometry and against the ground-truth structure's UDF, success and collision rates."""
    per: dict = {}
    provenance = None
    for f in sorted(out.glob("trajectories_*_s*.json")):
        d = json.loads(f.read_text())
        provenance = provenance or d.get("provenance")
        for label, row in d["fields"].items():
            per.setdefault(d["scene"], {}).setdefault(label, {}).setdefault(d["seed"], row)
    table: dict = {}
    for scene, labels in per.items():
        for label, by_seed in labels.items():
            rows = [by_seed[s] for s in sorted(by_seed)]
            table.setdefault(scene, {})[label] = {
                "seeds": sorted(by_seed),
                "dfd_vs_exact": bootstrap_mean_ci([r["dfd_vs_exact"] for r in rows]),
                "dfd_vs_ground_truth_udf": bootstrap_mean_ci([r.get("dfd_vs_ground_truth_udf", []) for r in rows]),
                "success_rate": bootstrap_mean_ci([[float(v) for v in r["success"]] for r in rows]),
                "collision_rate": bootstrap_mean_ci([[float(v) for v in r["collided"]] for r in rows]),
            }
    return {
        "experiment": "paper_trajectories_summary",
        "synthetic": True,
        "note": SYNTHETIC_NOTE,
        "structures": list(structures),
        "provenance": provenance,
        "table": table,
        "paper_dfd": PAPER_DFD,
        "paper_row_of": PAPER_DFD_ROW_OF,
        "interval": "percentile bootstrap, 2000 resamples: seeds with replacement, then starts within each seed",
    }


def paper_markdown(summary: dict) -> str:
    table = summary.get("table") or {}
    scenes = [s for s in ("bench", "garden", "office", "table", "cabinet", "stone") if s in table] + [
        s for s in table if s not in ("bench", "garden", "office", "table", "cabinet", "stone")
    ]
    lines = [
        "# Trajectories at the paper's UDF recipe\n",
        summary.get("note", ""),
        "",
        f"Recipe: {summary.get('recipe')}. Provenance: {summary.get('provenance')}. "
        f"Interval: {summary.get('interval')}.\n",
    ]
    labels = sorted({lab for s in scenes for lab in table[s]})
    for metric, title in (
        (
            "dfd_vs_ground_truth_udf",
            "DFD / |start - goal| against the ground-truth structure's UDF rollouts (the paper's protocol)",
        ),
        ("dfd_vs_exact", "DFD / |start - goal| against the exact-geometry rollouts"),
        ("success_rate", "success rate"),
        ("collision_rate", "collision rate"),
    ):
        lines += [f"## {title}\n", "| structure — field | " + " | ".join(scenes) + " |", "|---|" + "---|" * len(scenes)]
        for lab in labels:
            lines.append(f"| {lab} | " + " | ".join(fmt_ci(table[s].get(lab, {}).get(metric)) for s in scenes) + " |")
        if metric == "dfd_vs_ground_truth_udf":
            for ours, paper_row in PAPER_DFD_ROW_OF.items():
                lines.append(
                    f"| paper: {paper_row} (real scenes; beside {ours}/udf) | "
                    + " | ".join(paper_cell(PAPER_DFD, paper_row, s) for s in scenes)
                    + " |"
                )
        lines.append("")
    if summary.get("not_run"):
        lines.append(
            "Not run: " + ", ".join(f"{u['scene']} seed {u['seed']} ({u['reason']})" for u in summary["not_run"])
        )
    if summary.get("failed"):
        lines.append("Failed: " + ", ".join(f"{u['scene']} seed {u['seed']}: {u['error']}" for u in summary["failed"]))
    return "\n".join(lines) + "\n"


# ============================================================================ CLI


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--quick", action="store_true", help="tiny fits and rollouts (CPU smoke test)")
    parser.add_argument("--parts", nargs="+", default=["ablation", "paper"], choices=["ablation", "paper"])
    parser.add_argument(
        "--budget-s",
        type=float,
        default=None,
        help="per part: start no group/chunk after this (default: none for the ablation, "
        f"{DEFAULT_PAPER_BUDGET_S:.0f} s or $GPU_PAPER_BUDGET_S for the experiments)",
    )
    parser.add_argument("--clouds", type=Path, default=None, help="folder of make_paper_clouds.py NPZ")
    parser.add_argument("--scenes", nargs="+", default=None)
    parser.add_argument("--seeds", type=int, nargs="+", default=None)
    parser.add_argument(
        "--structures",
        nargs="+",
        default=None,
        help="part 2's structures (default: every one in the NPZ; ground_truth is always added)",
    )
    parser.add_argument(
        "--precision", default="highest", choices=["highest", "default"], help="part 2's matmul precision"
    )
    parser.add_argument(
        "--far-fraction", type=float, default=FAR_FRACTION, choices=list(FARS), help="part 2's far queries"
    )
    parser.add_argument("--output", default="abs", choices=list(READOUTS), help="part 2's read-out")
    args = parser.parse_args(argv)
    results = {}
    if "ablation" in args.parts:
        results["ablation"] = part_udf_ablation(
            args.out, args.quick, budget_s=args.budget_s, **({"seeds": tuple(args.seeds)} if args.seeds else {})
        )
        print(json.dumps(results["ablation"], indent=1), flush=True)
    if "paper" in args.parts:
        results["paper"] = part_paper_experiments(
            args.out,
            args.quick,
            clouds_dir=args.clouds,
            scenes=args.scenes,
            seeds=args.seeds,
            structures=args.structures,
            precision=args.precision,
            budget_s=DEFAULT_PAPER_BUDGET_S if args.budget_s is None else args.budget_s,
            far_fraction=args.far_fraction,
            output=args.output,
        )
        print(json.dumps(results["paper"], indent=1), flush=True)
    return results


if __name__ == "__main__":
    main()
