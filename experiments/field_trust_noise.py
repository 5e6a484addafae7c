"""How much range noise the scan cleaning leaves, by depth: no fit, the scene's exact surface.

For each sensor-like cloud of the suite (``field_trust.make_cloud``'s kinds ``sensor``: 10 views
at 160x120, ``sensor_single``: one view at 320x240; SYNTHETIC, ``vger_jax.scenes.sensor``) the
points that ``quick``'s flying-pixel filter keeps (factor 3, support 3, ramps; the sensor
model's own flying pixels left out, so that what is measured is range noise), before and after
the plane smoothing ``quick`` had before EXPERIMENTS.md 5.8 (``cloud.flying.plane_smoothed_grid``,
``fit="plane"``, factor 3; "smoothed" in the JSON) and ``quick``'s since (``fit="affine"``, the
point as an affine function of its pixel offset; "affine"), in bands of depth
from the camera:

* |signed distance| to the scene's exact surface (the error a distance field inherits; an
  error along the surface does not count): median, p99, p99.9, share beyond 0.02 and 0.04 m;
* the sensor model's depth-noise std at the band's middle, the band's median pixel footprint
  (``cloud.flying``'s s(p)) and their ratio: the smoothing takes a neighbour into its plane fit
  only within factor x footprint x ring of the pixel, so where the noise is of that size most
  neighbours are left out of the fit;
* the share of the 24 window neighbours that pass that test (the fit's support);
* the same distances after smoothing with a larger window (``--radii``, default 4: 9x9; quick's
  is 2: 5x5), with the plane fit. Where the depth noise is larger than the window's extent
  across the surface, the plane fitted to a 5x5 window takes its normal from the noise; the
  affine fit regresses on the noise-free pixel offsets instead.

    python experiments/field_trust_noise.py                       # all six scenes, both kinds
    python experiments/field_trust_noise.py --scenes office --kinds sensor_single --out /tmp/n.json
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

import vger_jax  # noqa: E402,F401  (sets XLA flags before jax starts)
from _common import SYNTHETIC_BANNER, environment, git_commit, markdown_table  # noqa: E402

BANDS = ((0.0, 1.5), (1.5, 2.5), (2.5, 3.5), (3.5, 5.0))
DEFAULT_OUT = Path(__file__).resolve().parent / "json" / "field_trust_noise.json"
FLYING_FACTOR, FLYING_SUPPORT, SMOOTH_FACTOR = 3.0, 3, 3.0


def measure(scene_name: str, kind: str, seed: int = 0, radii: tuple[int, ...] = (4,)) -> dict:
    from field_trust import SENSOR_VIEWS
    from vger_jax.cloud import flying
    from vger_jax.scenes.sensor import SensorModel, sensor_cloud
    from vger_jax.scenes.suite import get_scene

    scene = get_scene(scene_name)
    views = SENSOR_VIEWS[kind]
    model = SensorModel(seed=seed)
    _, scans = sensor_cloud(scene, **views, model=model)  # pyright: ignore[reportArgumentType]
    grid = np.stack([s.organised for s in scans]).astype(np.float64)
    fly = np.stack([s.flying for s in scans])
    centres = np.stack([np.asarray(s.camera.c2w).reshape(4, 4)[:3, 3] for s in scans])
    valid = np.all(np.isfinite(grid), -1)
    kept = flying.flying_pixel_grid_mask(grid, FLYING_FACTOR, FLYING_SUPPORT, ramps=True).reshape(valid.shape)
    use = valid & kept & ~fly
    smoothed = flying.plane_smoothed_grid(grid, SMOOTH_FACTOR, fit="plane")
    affine = flying.plane_smoothed_grid(grid, SMOOTH_FACTOR, fit="affine")
    wider = {
        f"smoothed_radius_{r}": flying.plane_smoothed_grid(grid, SMOOTH_FACTOR, radius=r, fit="plane") for r in radii
    }
    footprint = flying.pixel_footprint(grid)
    support = flying.plane_smoothing_support(grid, SMOOTH_FACTOR)
    depth = np.linalg.norm(grid - centres[:, None, None, :], axis=-1)
    errors = {
        name: np.abs(scene.signed_distance(points[use].astype(np.float32)).astype(np.float64))
        for name, points in (("raw", grid), ("smoothed", smoothed), ("affine", affine), *wider.items())
    }
    z = depth[use]
    bands = []
    for lo, hi in BANDS:
        sel = (z >= lo) & (z < hi)
        if sel.sum() < 100:
            continue
        mid = 0.5 * (lo + hi)
        sigma = model.noise_at_1m * mid**model.noise_power
        fp = float(np.median(footprint[use][sel]))
        row = {
            "depth_m": [lo, hi],
            "n_points": int(sel.sum()),
            "noise_std_m_at_middle": sigma,
            "footprint_m_median": fp,
            "noise_over_footprint": sigma / fp,
            "smoothing_support_share_median": float(np.median(support[use][sel])),
        }
        for name, err in errors.items():
            e = err[sel]
            row[name] = {
                "p50_m": float(np.percentile(e, 50)),
                "p99_m": float(np.percentile(e, 99)),
                "p999_m": float(np.percentile(e, 99.9)),
                "share_over_0.02_m": float((e > 0.02).mean()),
                "share_over_0.04_m": float((e > 0.04).mean()),
            }
        bands.append(row)
    return {"scene": scene_name, "kind": kind, "n_points": int(use.sum()), "bands": bands}


def main(argv=None) -> dict:
    from vger_jax.scenes.suite import SCENE_NAMES
    from vger_jax.storage import atomic_write_json, atomic_write_text

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", default=",".join(SCENE_NAMES), help="comma-separated scene names")
    parser.add_argument("--kinds", default="sensor,sensor_single", help="comma-separated: sensor, sensor_single")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--radii", default="4", help="comma-separated larger smoothing window radii to measure too (quick's: 2)"
    )
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = parser.parse_args(argv)
    radii = tuple(int(r) for r in args.radii.split(",") if r)
    kinds = args.kinds.split(",")
    bad = [k for k in kinds if k not in ("sensor", "sensor_single")]
    if bad:
        parser.error(f"unknown kinds {bad}; choose sensor, sensor_single")
    rows = [measure(scene, kind, args.seed, radii) for scene in args.scenes.split(",") for kind in kinds]
    payload = {
        "synthetic": SYNTHETIC_BANNER,
        "what": __doc__.split("\n\n")[0],
        "filters": {
            "flying_factor": FLYING_FACTOR,
            "flying_min_support": FLYING_SUPPORT,
            "smooth_factor": SMOOTH_FACTOR,
            "smooth_radius": 2,
            "smooth_fits": {"smoothed": "plane", "affine": "affine", "smoothed_radius_R": "plane"},
            "wider_radii": list(radii),
        },
        "commit": git_commit(),
        "environment": environment(),
        "rows": rows,
    }
    table = [
        [
            r["scene"],
            "10 x 160x120" if r["kind"] == "sensor" else "1 x 320x240",
            f"{b['depth_m'][0]}-{b['depth_m'][1]}",
            b["n_points"],
            f"{b['noise_over_footprint']:.2f}",
            f"{b['smoothing_support_share_median']:.2f}",
            f"{1e3 * b['raw']['p50_m']:.1f} / {1e3 * b['smoothed']['p50_m']:.1f}",
            f"{1e3 * b['raw']['p99_m']:.1f} / {1e3 * b['smoothed']['p99_m']:.1f}",
            f"{100 * b['raw']['share_over_0.02_m']:.2f} / {100 * b['smoothed']['share_over_0.02_m']:.2f}",
            f"{1e3 * b['affine']['p50_m']:.1f} / {1e3 * b['affine']['p99_m']:.1f} / {100 * b['affine']['share_over_0.02_m']:.2f}",
            *(
                f"{1e3 * b[f'smoothed_radius_{r}']['p50_m']:.1f} / {100 * b[f'smoothed_radius_{r}']['share_over_0.02_m']:.2f}"
                for r in radii
            ),
        ]
        for r in rows
        for b in r["bands"]
    ]
    header = [
        "scene",
        "views",
        "depth m",
        "points",
        "noise std / footprint",
        "smoothing support",
        "p50 mm raw / smoothed",
        "p99 mm raw / smoothed",
        "% > 2 cm raw / smoothed",
        "affine fit: p50 mm / p99 mm / % > 2 cm",
        *(f"radius {r}: p50 mm / % > 2 cm" for r in radii),
    ]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(args.out, payload)
    atomic_write_text(args.out.with_suffix(".md"), f"{SYNTHETIC_BANNER}\n\n" + markdown_table(header, table) + "\n")
    print(markdown_table(header, table))
    return payload


if __name__ == "__main__":
    main()
