"""Can a policy trust the fitted field? False and missed obstacles, presets x clouds of the scene suite.

    python experiments/field_trust.py                                    # all scenes, clouds, presets
    python experiments/field_trust.py --scenes cabinet --clouds fused --presets quick,quick_siren
    python experiments/field_trust.py --presets paper,paper_grid         # on a GPU
    python experiments/field_trust.py --scenes cabinet --clouds sensor,sensor_single --n-box 50000 --n-near 50000 \
        --filter-study none,3:3,4:3,5:3,4:6,5:8,6:12 --out experiments/json/field_trust_filter.json   # no fits

For each scene and cloud kind a point cloud is made (all synthetic):

* ``fused``: exact-depth fusion of K = 10 frames of the rendered video at 256x256 (the demo's
  cloud; ``evaluation.scene_suite.reconstruct(..., "fusion")``);
* ``single``: one exact-depth view (``single_exact``), the input camera, 256x256;
* ``sensor``: 10 sensor-like views (``scenes.sensor``: range noise, dropouts, NaNs, flying
  pixels at depth edges) at 160x120 along the same path, concatenated;
* ``sensor_single``: one sensor-like view of the input camera at 320x240.

Each preset's fit (``vger_jax.udf.fit_udf``) is scored by ``vger_jax.udf.safety`` against up
to four truths: ``cloud``, every finite input point (what ``vger fit`` reports); ``kept``, the
points the sparse-point filter kept (when it dropped any; ``vger fit``'s ``safety_kept``);
``exact``, the scene's exact geometry (signed distance; queries inside solids are left out;
near queries around the cloud's points); ``seen``, for the sensor kinds, the exact depth of the
same views (the real surface the sensor saw: no noise, no flying pixels, no dropouts). Results are appended to the JSON
after every fit, and a rerun skips the (scene, cloud, preset) triples already there.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import vger_jax  # noqa: F401  (sets XLA flags before jax starts)

# isort: split

import numpy as np

from _common import SYNTHETIC_BANNER, environment, git_commit, markdown_table

CLOUD_KINDS = ("fused", "single", "sensor", "sensor_single")
# The sensor-like kinds' views (scenes.sensor.sensor_cloud's arguments): ten along the video
# path at 160x120, or the input view alone at 320x240.
SENSOR_VIEWS = {
    "sensor": dict(n_views=10, width=160, height=120),
    "sensor_single": dict(n_views=1, width=320, height=240),
}
# Presets by another name: (UDFConfig preset, overrides), so that a table can hold quick with and
# without the grid stages of vger_jax.cloud.flying whichever is the default (EXPERIMENTS.md 5.4).
# quick_grid: the grid stages on organised scans, the sparse-point filter only on grid-less ones;
# quick_sparse: no grid stage, the sparse-point filter on every cloud with NaN rows.
# The smoothing and flying-pixel settings of every cleaning before EXPERIMENTS.md 5.8: the
# orthogonal plane fit, no stretched runs (quick's since: the affine fit, stretched runs on single views).
_PLANE = dict(smooth_fit="plane", flying_stretched="off")
PRESET_VARIANTS = {
    "quick_grid": (
        "quick",
        dict(
            flying_factor=3.0,
            flying_min_support=3,
            flying_ramps=True,
            smooth_factor=3.0,
            outlier_when="flattened",
            **_PLANE,
        ),
    ),
    # quick's cleaning before the affine smoothing and the stretched runs (EXPERIMENTS.md 5.8)
    "quick_plane": ("quick", dict(_PLANE)),
    # quick's cleaning before free-space carving (EXPERIMENTS.md 5.7)
    "quick_no_carving": ("quick", dict(carve_margin=None, **_PLANE)),
    # quick's cleaning before the grazing-angle ramps were kept (EXPERIMENTS.md 5.6)
    "quick_grid_no_ramps": (
        "quick",
        dict(
            flying_factor=3.0,
            flying_min_support=3,
            flying_ramps=False,
            smooth_factor=3.0,
            outlier_when="flattened",
            carve_margin=None,
            **_PLANE,
        ),
    ),
    "quick_sparse": (
        "quick",
        dict(flying_factor=None, smooth_factor=None, carve_margin=None, outlier_when="nonfinite"),
    ),
    # the paper's recipe with the grid blend and quick's scan cleaning (flying pixels, stretched
    # runs on single views, smoothing on the pixel grid, free-space carving on multi-view grids,
    # the sparse-point filter after flattening) and quick's guard (the corners' bound on several views)
    "paper_grid_clean": (
        "paper_grid",
        dict(
            flying_factor=3.0,
            flying_min_support=3,
            flying_ramps=True,
            flying_stretched="single_view",
            smooth_factor=3.0,
            carve_margin=0.05,
            outlier_factor=4.0,
            outlier_when="flattened",
            grid_guard_lower="by_views",
        ),
    ),
}
DEFAULT_OUT = Path(__file__).resolve().parent / "json" / "field_trust.json"


def make_cloud(
    scene_name: str, kind: str, seed: int = 0
) -> tuple[np.ndarray, object, np.ndarray | None, np.ndarray | None, tuple[int, int] | None]:
    """(points (M, 3) float32 metres, scene, seen, flying, grid) of one cloud kind (see the module docstring).

    The sensor kinds come as organised scans do: every pixel a row, NaN where there is no
    return (``vger fit`` loads an organised PCD so), views one after the other, and ``grid``
    = (height, width) of a view (``PointCloud.grid``); ``seen`` is the same views' exact depth
    (the surface the sensor saw, a truth) and ``flying`` (M,) marks the flying pixels. All
    three are None for the exact kinds."""
    from vger_jax.evaluation.scene_suite import BenchmarkSettings, prepare_case, reconstruct
    from vger_jax.scenes.sensor import SensorModel, sensor_cloud
    from vger_jax.scenes.suite import get_scene

    scene = get_scene(scene_name)
    if kind in ("fused", "single"):
        settings = BenchmarkSettings(width=256, height=256, reference_points=1000, seed=seed)
        case = prepare_case(scene, settings)
        recon = reconstruct(case, "fusion" if kind == "fused" else "single_exact", settings)
        return np.asarray(recon.to_point_cloud().points, np.float32), scene, None, None, None
    if kind not in ("sensor", "sensor_single"):
        raise ValueError(f"unknown cloud kind {kind!r}; choose from {CLOUD_KINDS}")
    views = SENSOR_VIEWS[kind]
    _, scans = sensor_cloud(scene, **views, model=SensorModel(seed=seed))  # pyright: ignore[reportArgumentType]
    seen, _ = sensor_cloud(scene, **views, model=SensorModel.exact())  # pyright: ignore[reportArgumentType]
    organised = np.concatenate([s.organised.reshape(-1, 3) for s in scans])
    flying = np.concatenate([s.flying.reshape(-1) for s in scans])
    return organised, scene, seen, flying, (views["height"], views["width"])


def cloud_file(folder: Path, scene_name: str, kind: str, seed: int) -> Path:
    return Path(folder) / f"{scene_name}_{kind}_s{seed}.npz"


def save_cloud(folder: Path, scene_name: str, kind: str, seed: int) -> Path:
    """``make_cloud``'s arrays as NPZ (for a machine without open3d, e.g. the GPU one)."""
    from vger_jax.storage import atomic_save_npz

    points, _, seen, flying, grid = make_cloud(scene_name, kind, seed)
    arrays = {"points": points}
    if seen is not None:
        arrays.update(seen=np.asarray(seen, np.float32), flying=np.asarray(flying, bool), grid=np.asarray(grid))
    path = cloud_file(folder, scene_name, kind, seed)
    atomic_save_npz(path, **arrays)
    return path


def load_cloud(folder: Path, scene_name: str, kind: str, seed: int):
    """``make_cloud``'s tuple from ``save_cloud``'s NPZ (the scene is rebuilt: its exact distance
    is JAX, no open3d)."""
    from vger_jax.scenes.suite import get_scene

    path = cloud_file(folder, scene_name, kind, seed)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no saved cloud (make it with --save-clouds {folder} where open3d is)")
    with np.load(path) as d:
        grid = tuple(int(v) for v in d["grid"]) if "grid" in d else None
        seen = d.get("seen", None)
        flying = d.get("flying", None)
        return d["points"], get_scene(scene_name), seen, flying, grid


def exact_distance(scene):
    """The scene's signed distance (world points -> metres, < 0 inside: those queries are left out)."""
    return lambda x: scene.signed_distance(np.asarray(x, np.float32)).astype(np.float64)


def run_one(scene_name: str, kind: str, preset: str, args, cache: dict) -> dict:
    from vger_jax.cloud import PointCloud
    from vger_jax.udf import UDFConfig, fit_udf
    from vger_jax.udf.safety import SafetyThresholds, field_safety, safety_queries
    from vger_jax.udf.train import prepare_points

    key = (scene_name, kind)
    if key not in cache:
        t0 = time.perf_counter()
        cache.clear()  # one cloud at a time: the queries of a 300 000-point cloud are big
        if args.load_clouds:
            made = load_cloud(args.load_clouds, scene_name, kind, args.seed)
        else:
            made = make_cloud(scene_name, kind, args.seed)
        cache[key] = {"points": made, "cloud_s": time.perf_counter() - t0}
    entry = cache[key]
    pts, scene, seen, flying, grid = entry["points"]
    overrides = {"steps": args.steps} if args.steps else {}
    base, variant = PRESET_VARIANTS.get(preset, (preset, {}))
    config = UDFConfig.preset(base, seed=args.seed, **variant, **overrides)
    thresholds = SafetyThresholds(n_box=args.n_box, n_near=args.n_near)
    cloud = PointCloud(points=pts, source=f"{scene_name}/{kind}", grid=grid)
    t0, c0 = time.perf_counter(), time.process_time()
    result = fit_udf(cloud, config, safety=None)
    fit_s, fit_cpu_s = time.perf_counter() - t0, time.process_time() - c0
    tr = result.transform
    finite = np.all(np.isfinite(pts), axis=1)
    full_n = (np.asarray(pts, np.float64)[finite] - tr.center) / tr.scale
    prepared = prepare_points(cloud, config)  # the same preprocessing again: the points the filter kept
    kept_n = prepared.full
    filter_counts: dict[str, int | None] = {"n_given": int(len(full_n)), "n_kept": int(len(kept_n))}
    if flying is not None:
        kept_rows = np.isin(np.flatnonzero(finite), prepared.kept_rows)  # the finite rows the cleaning kept
        fly_kept = int((kept_rows & flying[finite]).sum())
        filter_counts.update(n_flying=int(flying[finite].sum()), n_flying_kept=fly_kept)
    truths = ["cloud", "exact"] + (["seen"] if seen is not None else [])
    also_lower = [g for g in getattr(args, "also_guard_lower", None) or [] if g != config.grid_guard_lower]
    if len(kept_n) < len(full_n):
        truths.append("kept")
    reports = {}
    for truth in truths:
        if truth == "kept":
            queries = safety_queries(kept_n, center=tr.center, scale=tr.scale, thresholds=thresholds)
        else:
            if truth not in entry:
                t1 = time.perf_counter()
                reference = (np.asarray(seen, np.float64) - tr.center) / tr.scale if truth == "seen" else full_n
                entry[truth] = safety_queries(
                    reference,
                    center=tr.center,
                    scale=tr.scale,
                    thresholds=thresholds,
                    true_distance=exact_distance(scene) if truth == "exact" else None,
                )
                entry[truth + "_s"] = time.perf_counter() - t1
            queries = entry[truth]
        reports[truth] = field_safety(
            result.udf.normalized, center=tr.center, scale=tr.scale, queries=queries
        ).to_dict()
        for lower in also_lower:  # the same fit read with another lower clip of the guard
            other = dataclasses.replace(result.udf, config=dataclasses.replace(config, grid_guard_lower=lower))
            alt = reports.setdefault(f"guard_lower={lower}", {})
            alt[truth] = field_safety(other.normalized, center=tr.center, scale=tr.scale, queries=queries).to_dict()
    return {
        "scene": scene_name,
        "cloud": kind,
        "preset": preset,
        "n_cloud_points": int(finite.sum()),
        "n_rows": int(len(pts)),
        "n_points_fitted": result.report["n_points"],
        "preprocessing": result.report["preprocessing"],
        "filter": filter_counts,
        "steps": config.total_steps,
        "fit_s": fit_s,
        "fit_cpu_s": fit_cpu_s,
        "timings": result.report["timings"],
        "config": config.to_dict(),
        "safety": reports,
        "cloud_s": entry["cloud_s"],
    }


def markdown(rows: list[dict]) -> str:
    def rates(r: dict, truth: str) -> str:
        rep = r["safety"].get(truth)
        if rep is None:
            return "–"
        return f"{100 * rep['false_obstacle_rate']:.2f} / {rep['n_phantom']} / {100 * rep['missed_obstacle_rate']:.2f}"

    table = []
    for r in rows:
        f = r.get("filter", {})
        dropped = f"{f['n_given'] - f['n_kept']}" if f else "–"
        if f.get("n_flying") is not None and f.get("n_flying_kept") is not None:
            dropped += f" ({f['n_flying'] - f['n_flying_kept']} of {f['n_flying']} flying)"
        table.append(
            [
                r["scene"],
                r["cloud"],
                r["preset"],
                r["n_cloud_points"],
                dropped,
                f"{r['fit_s']:.0f}",
                f"{r['fit_cpu_s']:.0f}" if "fit_cpu_s" in r else "–",
                rates(r, "cloud"),
                rates(r, "kept"),
                rates(r, "exact"),
                rates(r, "seen"),
            ]
        )
    headers = [
        "scene",
        "cloud",
        "preset",
        "points",
        "filter dropped",
        "fit wall s",
        "fit CPU s",
        "given cloud: false % / phantoms / missed %",
        "kept cloud",
        "exact geometry",
        "seen surface",
    ]
    return markdown_table(headers, table)


# "F:K": sparse-point filter, outlier_factor:outlier_min_neighbors; "fly:F:S": flying-pixel filter,
# flying_factor:flying_min_support ("fly:F:S:ramp": keeping grazing-angle ramps, flying_ramps;
# "fly:F:S:ramp:stretch": also keeping stretched runs on every grid, flying_stretched="always");
# "fly:F:S+F:K": both, the flying-pixel filter first (as prepare_points);
# "oracle": drops exactly the flying pixels the sensor model made; "smooth:F": plane smoothing on
# the pixel grid with the orthogonal plane fit (cloud.flying.plane_smoothed_grid, fit="plane", factor F;
# "smooth:F:N": N passes; what "smooth" meant in every JSON before section 5.8), "affine:F[:N]" the
# same with the affine fit on the pixel offsets (fit="affine", quick's since 5.8), applied to the
# points the others keep; "carve:M": free-space carving (cloud.carving.free_space_keep, relative margin M).
FILTER_VARIANTS = "none,3:3,4:3,5:3,4:6,fly:2:3,fly:3:3,fly:3:4,fly:3:3+4:3,fly:3:3+5:3"


def _error_summary(points_n: np.ndarray, scene, tr) -> dict:
    """|exact signed distance| of normalised points (normalised units): percentiles and the count
    beyond half the false-obstacle distance (0.025: a point that far off can make a false obstacle)."""
    world = (np.asarray(points_n, np.float64) * tr.scale + tr.center).astype(np.float32)
    err = np.abs(exact_distance(scene)(world)) / tr.scale
    p50, p90, p99, p999 = (float(v) for v in np.percentile(err, [50, 90, 99, 99.9]))
    return {"p50": p50, "p90": p90, "p99": p99, "p99.9": p999, "n_beyond_0.025": int((err > 0.025).sum())}


def filter_study(scene_name: str, kind: str, variants: str, thresholds) -> list[dict]:
    """Which point filter for sensor clouds, without a fit: the field a perfect network would
    give, the guarded blend (``grid.blend_for_config``, quick's settings) of the exact distance to the kept points
    with the distance grid built from them, scored against the four truths. Filters: the
    sparse-point filter (``udf.outliers``), the flying-pixel filter on the pixel grid
    (``cloud.flying``), or both (see ``FILTER_VARIANTS``); each row has its CPU time."""
    import jax.numpy as jnp
    from scipy.spatial import cKDTree  # pyright: ignore[reportAttributeAccessIssue]

    from vger_jax.cloud import PointCloud, flying_pixel_mask, prepare_cloud
    from vger_jax.cloud.carving import free_space_keep
    from vger_jax.cloud.flying import plane_smoothed_grid
    from vger_jax.udf import UDFConfig
    from vger_jax.udf.grid import blend_for_config, distance_grid
    from vger_jax.udf.outliers import sparse_point_mask
    from vger_jax.udf.safety import safety_queries

    pts, scene, seen, flying, grid = make_cloud(scene_name, kind)
    if seen is None or flying is None or grid is None:
        raise ValueError("the filter study is for the sensor kinds")
    finite = np.all(np.isfinite(pts), axis=1)
    full, tr, _ = prepare_cloud(PointCloud(points=pts), n_points=int(finite.sum()), method="uniform", seed=0)
    given = np.asarray(full.points, np.float64)  # prepare_cloud keeps the order of the finite rows at n = all
    fly = flying[finite]
    # the guard's lower clip does not act on exact distances (both bounds are <= d)
    cfg = UDFConfig.quick(grid_guard_lower="interpolated")
    common = dict(center=tr.center, scale=tr.scale, thresholds=thresholds)
    fixed = {
        "cloud": safety_queries(given, **common),
        "exact": safety_queries(given, true_distance=exact_distance(scene), **common),
        "seen": safety_queries((np.asarray(seen, np.float64) - tr.center) / tr.scale, **common),
    }
    rows = []
    organised = PointCloud(points=pts, grid=grid)
    raw = given
    for variant in variants.split(","):
        c0 = time.process_time()
        keep = np.ones(len(given), bool)
        given = raw
        smoothed = None
        smoothing = ("smooth:", "affine:")
        for part in sorted(variant.split("+"), key=lambda part: not part.startswith(smoothing)):
            if part == "none":
                continue
            if part.startswith(smoothing):  # before the other parts, as in prepare_cloud
                kind_, factor, *passes = part.split(":")
                fit = "plane" if kind_ == "smooth" else "affine"
                smoothed = organised.grid_points()
                for _ in range(int(passes[0]) if passes else 1):
                    smoothed = plane_smoothed_grid(smoothed, float(factor), fit=fit)
                given = tr.to_normalized(smoothed.reshape(-1, 3)[finite])
                continue
            if part.startswith("carve:"):  # free-space carving (cloud.carving), after the smoothing
                carve_keep, _ = free_space_keep(organised.grid_points(), float(part.split(":")[1]), smoothed)
                keep &= carve_keep.reshape(-1)[finite]
                continue
            if part == "oracle":  # drops exactly the flying pixels (the sensor model's mask): the floor
                keep &= ~fly
                continue
            if part.startswith("fly:"):
                _, factor, support, *ramp = part.split(":")
                keep &= flying_pixel_mask(
                    organised, float(factor), int(support), ramps="ramp" in ramp, stretched="stretch" in ramp
                )[finite]
            else:
                factor, neighbours = part.split(":")
                idx = np.flatnonzero(keep)
                keep[idx[~sparse_point_mask(given[idx], float(factor), int(neighbours))]] = False
        filter_cpu_s = time.process_time() - c0
        kept = given[keep]
        dgrid = jnp.asarray(distance_grid(kept, cfg.grid_resolution, cfg.grid_half_width))
        tree = cKDTree(kept)

        def field(x: np.ndarray) -> np.ndarray:
            d = jnp.asarray(tree.query(x, k=1, workers=-1)[0], jnp.float32)
            return np.asarray(blend_for_config(d, jnp.asarray(x, jnp.float32), dgrid, cfg))

        row = {
            "scene": scene_name,
            "cloud": kind,
            "filter": variant,
            "n_given": int(len(given)),
            "n_dropped": int((~keep).sum()),
            "n_flying": int(fly.sum()),
            "n_flying_dropped": int((~keep & fly).sum()),
            "filter_cpu_s": filter_cpu_s,
            # How far the kept points lie from the scene's surface (normalised): noise, flying pixels.
            "kept_exact_error": _error_summary(kept, scene, tr),
            "truths": {},
        }
        for truth, q in {**fixed, "kept": safety_queries(kept, **common)}.items():
            f_box, f_near = field(q.box), field(q.near)
            th = q.thresholds
            false_cand = q.d_box >= th.false_min_distance
            missed_cand = q.d_near <= th.missed_max_distance
            row["truths"][truth] = {
                "false_obstacle_rate": float(
                    (false_cand & (f_box < th.false_ratio * q.d_box)).sum() / false_cand.sum()
                ),
                "n_phantom": int(((q.d_box >= th.phantom_min_distance) & (f_box < th.phantom_max_value)).sum()),
                "missed_obstacle_rate": float(
                    (missed_cand & (f_near > q.d_near + th.missed_margin)).sum() / missed_cand.sum()
                ),
            }
        print(scene_name, kind, variant, row["n_dropped"], row["n_flying_dropped"], row["truths"], flush=True)
        rows.append(row)
    return rows


def main(argv=None) -> dict:
    from vger_jax.scenes.suite import SCENE_NAMES
    from vger_jax.storage import atomic_write_json, atomic_write_text
    from vger_jax.udf.safety import SafetyThresholds

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", default=",".join(SCENE_NAMES), help="comma-separated scene names")
    parser.add_argument("--clouds", default=",".join(CLOUD_KINDS), help=f"comma-separated, of {CLOUD_KINDS}")
    parser.add_argument(
        "--presets",
        default="quick,quick_siren",
        help=f"comma-separated UDFConfig presets, or of {sorted(PRESET_VARIANTS)}",
    )
    parser.add_argument("--steps", type=int, default=None, help="override every preset's steps (smoke runs)")
    parser.add_argument("--n-box", type=int, default=100_000)
    parser.add_argument("--n-near", type=int, default=100_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--machine", default="", help="where it runs, for the record (e.g. '2-core CPU, shared, contended')"
    )
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    parser.add_argument(
        "--also-guard-lower",
        default="",
        help="comma-separated grid_guard_lower values (corners, interpolated) to score each fit with as well "
        "(the same network; the safety under 'guard_lower=<value>' in each row)",
    )
    parser.add_argument(
        "--filter-study",
        default=None,
        metavar="VARIANTS",
        help=f"no fits: score sparse-point filters (e.g. {FILTER_VARIANTS}) on the sensor clouds with the exact "
        "distance to the kept points in the network's place; writes --out",
    )
    parser.add_argument(
        "--save-clouds",
        type=Path,
        default=None,
        metavar="DIR",
        help="no fits: write each (scene, cloud) as DIR/<scene>_<cloud>_s<seed>.npz (needs open3d) and stop",
    )
    parser.add_argument(
        "--load-clouds",
        type=Path,
        default=None,
        metavar="DIR",
        help="read the clouds from --save-clouds' NPZ instead of rendering them (a machine without open3d)",
    )
    args = parser.parse_args(argv)
    args.also_guard_lower = [g for g in args.also_guard_lower.split(",") if g]

    import json

    if args.save_clouds:
        for scene_name in args.scenes.split(","):
            for kind in args.clouds.split(","):
                print(save_cloud(args.save_clouds, scene_name, kind, args.seed), flush=True)
        return {}

    if args.filter_study:
        thresholds = SafetyThresholds(n_box=args.n_box, n_near=args.n_near)
        study = {"synthetic": SYNTHETIC_BANNER, "machine": args.machine, "commit": git_commit(), "rows": []}
        for scene_name in args.scenes.split(","):
            for kind in args.clouds.split(","):
                study["rows"] += filter_study(scene_name, kind, args.filter_study, thresholds)
                atomic_write_json(args.out, study)
        return study

    payload = {"synthetic": SYNTHETIC_BANNER, "rows": []}
    if args.out.is_file():
        payload = json.loads(args.out.read_text())
    done = {(r["scene"], r["cloud"], r["preset"], r["steps_override"]) for r in payload["rows"]}
    cache: dict = {}
    for scene_name in args.scenes.split(","):
        for kind in args.clouds.split(","):
            for preset in args.presets.split(","):
                if (scene_name, kind, preset, args.steps) in done:
                    continue
                row = run_one(scene_name, kind, preset, args, cache)
                row.update(
                    steps_override=args.steps,
                    machine=args.machine,
                    commit=git_commit(),
                    environment=environment(),
                    n_box=args.n_box,
                    n_near=args.n_near,
                )
                payload["rows"].append(row)
                atomic_write_json(args.out, payload)
                atomic_write_text(args.out.with_suffix(".md"), markdown(payload["rows"]))
                c = row["safety"]["cloud"]
                print(
                    f"{scene_name}/{kind}/{preset}: fit {row['fit_s']:.0f} s, false {100 * c['false_obstacle_rate']:.2f} %, "
                    f"phantoms {c['n_phantom']}, missed {100 * c['missed_obstacle_rate']:.2f} % (cloud truth); "
                    f"exact: false {100 * row['safety']['exact']['false_obstacle_rate']:.2f} %, "
                    f"missed {100 * row['safety']['exact']['missed_obstacle_rate']:.2f} %",
                    flush=True,
                )
    return payload


if __name__ == "__main__":
    main()
