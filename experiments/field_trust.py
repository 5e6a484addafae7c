"""Can a policy trust the fitted field? False and missed obstacles, presets x clouds of the scene suite.

    python experiments/field_trust.py                                    # all scenes, clouds, presets
    python experiments/field_trust.py --scenes cabinet --clouds fused --presets quick,quick_siren
    python experiments/field_trust.py --presets paper,paper_grid         # on a GPU

For each scene and cloud kind a point cloud is made (all synthetic):

* ``fused``: exact-depth fusion of K = 10 frames of the rendered video at 256x256 (the demo's
  cloud; ``scenes.benchmark.reconstruct(..., "fusion")``);
* ``single``: one exact-depth view (``single_exact``), the input camera, 256x256;
* ``sensor``: 10 sensor-like views (``scenes.sensor``: range noise, dropouts, NaNs, flying
  pixels at depth edges) at 160x120 along the same path, concatenated;
* ``sensor_single``: one sensor-like view of the input camera at 320x240.

Each preset's fit (``vger_jax.udf.fit_udf``) is scored by ``vger_jax.udf.safety`` against two
truths: the full input cloud (what ``vger fit`` reports) and the scene's exact geometry
(signed distance; queries inside solids are left out; near queries around the cloud's points). Results are appended to the JSON
after every fit, and a rerun skips the (scene, cloud, preset) triples already there.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import vger_jax  # noqa: F401  (sets XLA flags before jax starts)

# isort: split

import numpy as np

from _common import SYNTHETIC_BANNER, environment, git_commit, markdown_table

CLOUD_KINDS = ("fused", "single", "sensor", "sensor_single")
DEFAULT_OUT = Path(__file__).resolve().parent / "json" / "field_trust.json"


def make_cloud(scene_name: str, kind: str, seed: int = 0) -> tuple[np.ndarray, object]:
    """(points (M, 3) float32 metres, scene) of one cloud kind (see the module docstring)."""
    from vger_jax.scenes.benchmark import BenchmarkSettings, prepare_case, reconstruct
    from vger_jax.scenes.sensor import SensorModel, sensor_cloud
    from vger_jax.scenes.suite import get_scene

    scene = get_scene(scene_name)
    if kind in ("fused", "single"):
        settings = BenchmarkSettings(width=256, height=256, reference_points=1000, seed=seed)
        case = prepare_case(scene, settings)
        recon = reconstruct(case, "fusion" if kind == "fused" else "single_exact", settings)
        pts = np.asarray(recon.to_point_cloud().points, np.float32)
    elif kind == "sensor":
        pts, _ = sensor_cloud(scene, n_views=10, width=160, height=120, model=SensorModel(seed=seed))
    elif kind == "sensor_single":
        pts, _ = sensor_cloud(scene, n_views=1, width=320, height=240, model=SensorModel(seed=seed))
    else:
        raise ValueError(f"unknown cloud kind {kind!r}; choose from {CLOUD_KINDS}")
    return pts, scene


def exact_distance(scene):
    """The scene's signed distance (world points -> metres, < 0 inside: those queries are left out)."""
    return lambda x: scene.signed_distance(np.asarray(x, np.float32)).astype(np.float64)


def run_one(scene_name: str, kind: str, preset: str, args, cache: dict) -> dict:
    from vger_jax.cloud import PointCloud
    from vger_jax.udf import UDFConfig, fit_udf
    from vger_jax.udf.safety import SafetyThresholds, field_safety, safety_queries

    key = (scene_name, kind)
    if key not in cache:
        t0 = time.perf_counter()
        cache.clear()  # one cloud at a time: the queries of a 300 000-point cloud are big
        cache[key] = {"points": make_cloud(scene_name, kind, args.seed), "cloud_s": time.perf_counter() - t0}
    entry = cache[key]
    pts, scene = entry["points"]
    overrides = {"steps": args.steps} if args.steps else {}
    config = UDFConfig.preset(preset, seed=args.seed, **overrides)
    thresholds = SafetyThresholds(n_box=args.n_box, n_near=args.n_near)
    t0, c0 = time.perf_counter(), time.process_time()
    result = fit_udf(PointCloud(points=pts, source=f"{scene_name}/{kind}"), config, safety=None)
    fit_s, fit_cpu_s = time.perf_counter() - t0, time.process_time() - c0
    tr = result.transform
    full_n = (np.asarray(pts, np.float64)[np.all(np.isfinite(pts), axis=1)] - tr.center) / tr.scale
    reports = {}
    for truth in ("cloud", "exact"):
        if truth not in entry:
            t1 = time.perf_counter()
            entry[truth] = safety_queries(
                full_n,
                center=tr.center,
                scale=tr.scale,
                thresholds=thresholds,
                true_distance=exact_distance(scene) if truth == "exact" else None,
            )
            entry[truth + "_s"] = time.perf_counter() - t1
        reports[truth] = field_safety(
            result.udf.normalized, center=tr.center, scale=tr.scale, queries=entry[truth]
        ).to_dict()
    return {
        "scene": scene_name,
        "cloud": kind,
        "preset": preset,
        "n_cloud_points": int(len(pts)),
        "n_points_fitted": result.report["n_points"],
        "steps": config.total_steps,
        "fit_s": fit_s,
        "fit_cpu_s": fit_cpu_s,
        "timings": result.report["timings"],
        "config": config.to_dict(),
        "safety": reports,
        "cloud_s": entry["cloud_s"],
    }


def markdown(rows: list[dict]) -> str:
    table = []
    for r in rows:
        c, e = r["safety"]["cloud"], r["safety"]["exact"]
        table.append(
            [
                r["scene"],
                r["cloud"],
                r["preset"],
                r["n_cloud_points"],
                r["steps"],
                f"{r['fit_s']:.0f}",
                f"{100 * c['false_obstacle_rate']:.2f}",
                c["n_phantom"],
                f"{100 * c['missed_obstacle_rate']:.2f}",
                f"{100 * e['false_obstacle_rate']:.2f}",
                e["n_phantom"],
                f"{100 * e['missed_obstacle_rate']:.2f}",
                f"{c['worst_under_read']:.3f}",
                f"{c['worst_over_read']:.3f}",
            ]
        )
    headers = [
        "scene",
        "cloud",
        "preset",
        "points",
        "steps",
        "fit s",
        "false % (cloud)",
        "phantoms (cloud)",
        "missed % (cloud)",
        "false % (exact)",
        "phantoms (exact)",
        "missed % (exact)",
        "worst under (cloud)",
        "worst over (cloud)",
    ]
    return markdown_table(headers, table)


def main(argv=None) -> dict:
    from vger_jax.scenes.suite import SCENE_NAMES
    from vger_jax.storage import atomic_write_json, atomic_write_text

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", default=",".join(SCENE_NAMES), help="comma-separated scene names")
    parser.add_argument("--clouds", default=",".join(CLOUD_KINDS), help=f"comma-separated, of {CLOUD_KINDS}")
    parser.add_argument("--presets", default="quick,quick_siren", help="comma-separated UDFConfig presets")
    parser.add_argument("--steps", type=int, default=None, help="override every preset's steps (smoke runs)")
    parser.add_argument("--n-box", type=int, default=100_000)
    parser.add_argument("--n-near", type=int, default=100_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--machine", default="", help="where it runs, for the record (e.g. '2-core CPU, shared, contended')"
    )
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = parser.parse_args(argv)

    import json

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
