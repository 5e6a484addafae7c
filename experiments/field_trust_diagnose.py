"""What the false and missed obstacles left after `quick`'s scan cleaning are made of (no fit).

    python experiments/field_trust_diagnose.py --scans cabinet/sensor,cabinet/sensor_single,office/sensor \
        --out experiments/json/field_trust_diagnose.json

For each sensor-like scan (``field_trust.make_cloud``; SYNTHETIC) the cleaning of ``vger fit``'s
default (``UDFConfig.quick``, ``udf.train.prepare_points``) runs on the organised scan, and the
field is the exact distance to the points it kept (the perfect-network proxy, here without the
distance grid). Against the seen surface (the exact depth of the same views), with
``udf.safety.safety_queries``' box and near queries:

* false obstacles (box queries with d >= 0.05 that read f < d/2): the kept points nearest to
  them ("culprits"): how many, how many are flying pixels of the sensor model, how far they lie
  from the scene's exact surface; and how many of the false queries lie within 0.05 of the exact
  geometry (near a real surface no view saw: not a false obstacle in the world);
* missed obstacles (near queries with d <= 0.02 that read f > d + 0.02): the pixel of the
  nearest seen point, by what happened to it: no return from the sensor (dropout, edge dropout,
  beyond range), a return the cleaning dropped, or a kept return.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import vger_jax  # noqa: F401  (sets XLA flags before jax starts)

# isort: split

import numpy as np

from _common import SYNTHETIC_BANNER, environment, git_commit

DEFAULT_OUT = Path(__file__).resolve().parent / "json" / "field_trust_diagnose.json"


def diagnose(scene_name: str, kind: str, n_box: int, n_near: int, seed: int = 0) -> dict:
    from scipy.spatial import cKDTree  # pyright: ignore[reportAttributeAccessIssue]

    from field_trust import SENSOR_VIEWS, exact_distance, make_cloud
    from vger_jax.cloud import PointCloud
    from vger_jax.udf import UDFConfig
    from vger_jax.udf.safety import SafetyThresholds, safety_queries
    from vger_jax.udf.train import prepare_points

    pts, scene, seen, flying, grid = make_cloud(scene_name, kind, seed)
    if seen is None or flying is None or grid is None:
        raise ValueError(f"{scene_name}/{kind}: the diagnosis is for the sensor kinds")
    config = UDFConfig.quick()
    prepared = prepare_points(PointCloud(points=pts, grid=grid, source=f"{scene_name}/{kind}"), config)
    tr = prepared.transform
    kept = prepared.full
    returned = np.all(np.isfinite(pts), axis=1)  # the sensor's returns, one row per pixel
    kept_mask = np.zeros(len(pts), bool)
    kept_mask[prepared.kept_rows] = True

    # The seen surface, pixel by pixel: the same views' exact depth, organised like the scan.
    from vger_jax.scenes.sensor import SensorModel, sensor_cloud

    views = SENSOR_VIEWS[kind]
    _, exact_scans = sensor_cloud(scene, **views, model=SensorModel.exact())  # pyright: ignore[reportArgumentType]
    exact_rows = np.concatenate([s.organised.reshape(-1, 3) for s in exact_scans])
    seen_rows = np.flatnonzero(np.all(np.isfinite(exact_rows), axis=1))
    seen_n = tr.to_normalized(exact_rows[seen_rows].astype(np.float64))
    assert len(seen_n) == len(seen)  # the same surface make_cloud returns

    th = SafetyThresholds(n_box=n_box, n_near=n_near)  # the query stream of field_trust.py
    q = safety_queries(seen_n, center=tr.center, scale=tr.scale, thresholds=th)
    tree = cKDTree(kept)
    f_box, nearest_box = tree.query(q.box, k=1, workers=-1)
    f_near = tree.query(q.near, k=1, workers=-1)[0]
    exact_box = exact_distance(scene)(tr.center + tr.scale * q.box) / tr.scale

    candidates = q.d_box >= th.false_min_distance
    false = candidates & (f_box < th.false_ratio * q.d_box)
    culprits = np.unique(nearest_box[false])
    culprit_rows = prepared.kept_rows[culprits]
    culprit_error = np.abs(exact_distance(scene)(tr.center + tr.scale * kept[culprits])) / tr.scale
    near_real = false & (exact_box < th.false_min_distance)

    missed_candidates = q.d_near <= th.missed_max_distance
    missed = missed_candidates & (f_near > q.d_near + th.missed_margin)
    seen_tree = cKDTree(seen_n)
    pixel = seen_rows[seen_tree.query(q.near[missed], k=1, workers=-1)[1]]
    no_return = ~returned[pixel]
    cleaned = returned[pixel] & ~kept_mask[pixel]

    def quantiles(x: np.ndarray) -> dict:
        if len(x) == 0:
            return {}
        return {k: float(v) for k, v in zip(("p10", "p50", "p90"), np.percentile(x, [10, 50, 90]))}

    return {
        "scene": scene_name,
        "cloud": kind,
        "n_pixels": int(len(pts)),
        "n_returned": int(returned.sum()),
        "n_kept": int(len(kept)),
        "n_flying": int(flying.sum()),
        "n_flying_kept": int((kept_mask & flying).sum()),
        "false": {
            "rate": float(false.sum() / max(candidates.sum(), 1)),
            "n_queries": int(false.sum()),
            "n_candidates": int(candidates.sum()),
            "n_within_false_min_distance_of_exact_geometry": int(near_real.sum()),
            "n_culprit_points": int(len(culprits)),
            "n_culprit_flying": int(flying[culprit_rows].sum()),
            "culprit_exact_error": quantiles(culprit_error),
        },
        "missed": {
            "rate": float(missed.sum() / max(missed_candidates.sum(), 1)),
            "n_queries": int(missed.sum()),
            "n_candidates": int(missed_candidates.sum()),
            "nearest_seen_pixel_no_return": int(no_return.sum()),
            "nearest_seen_pixel_returned_but_cleaned": int(cleaned.sum()),
            "nearest_seen_pixel_kept": int((~no_return & ~cleaned).sum()),
        },
    }


def main(argv=None) -> dict:
    from vger_jax.storage import atomic_write_json

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scans", default="cabinet/sensor,cabinet/sensor_single,office/sensor,office/sensor_single")
    parser.add_argument("--n-box", type=int, default=100_000)
    parser.add_argument("--n-near", type=int, default=100_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = parser.parse_args(argv)
    from vger_jax.udf import UDFConfig

    payload = {
        "synthetic": SYNTHETIC_BANNER,
        "commit": git_commit(),
        "environment": environment(),
        "config": UDFConfig.quick().to_dict(),  # the cleaning diagnosed: vger fit's default
        "rows": [],
    }
    for spec in args.scans.split(","):
        scene_name, kind = spec.split("/")
        row = diagnose(scene_name, kind, args.n_box, args.n_near, args.seed)
        payload["rows"].append(row)
        atomic_write_json(args.out, payload)
        f, m = row["false"], row["missed"]
        print(
            f"{spec}: false {100 * f['rate']:.3f} % ({f['n_queries']}; {f['n_within_false_min_distance_of_exact_geometry']} "
            f"within 0.05 of the exact geometry), {f['n_culprit_points']} culprit points ({f['n_culprit_flying']} flying); "
            f"missed {100 * m['rate']:.3f} % ({m['n_queries']}: no return {m['nearest_seen_pixel_no_return']}, "
            f"cleaned {m['nearest_seen_pixel_returned_but_cleaned']}, kept {m['nearest_seen_pixel_kept']})",
            flush=True,
        )
    return payload


if __name__ == "__main__":
    main()
