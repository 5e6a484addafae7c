"""Real scans: the default fit's false and missed obstacles, and how often the policy gets there.

The scans are public test data of the Point Cloud Library (``experiments/data/real_scans/``,
BSD licence, README there): an organised 640x480 stereo scan of a table top and an organised
640x480 Kinect scan of an office, each with NaN pixels. What a user does with a scan of their
own, through the same functions as ``vger fit`` and ``vger rollout``:

1. ``vger fit SCAN`` with the default preset (``fit_command``): the fit's own safety report,
   against every finite point of the scan (``safety``) and against the points its cleaning kept
   (``safety_kept``). These scans have no exact geometry; the cloud is the only truth.
2. Goals: ``--goals`` per scan, in free space the sensor saw (on the line of sight to a scan
   point, at 20-90 % of its range) with at least ``goal_clearance`` (metres) from every finite
   point of the scan.
3. Two sets of 64 random starts per goal, both ``vger rollout FIT --goal G --random-starts 64
   --cloud SCAN``: ``--starts-in box`` (uniform in the box, clear of the surface by the field;
   some lie behind the measured surface, in space the sensor never saw: behind a wall, inside a
   cabinet) and ``--starts-in seen`` (the default: the same, but only in the free space the
   organised scan saw, ``vger_jax.cloud.seen_space``). Each with the guided policy (the
   default: geodesic guidance, the metric on approach only), the same guidance under the
   paper's two-sided metric (``guided_two_sided``) and the paper's policy (``--guidance
   none``): reach %, collisions by the field, and each
   trajectory's closest approach to every finite point of the scan, to the points the cleaning
   kept, and to the points it dropped (flying pixels, sparse points), in metres; the share of
   trajectories that come within the robot radius (0.02 m) of each.

    python experiments/real_scans.py                      # both scans, ~12 min on the 2-core CPU
    python experiments/real_scans.py --scans pcl_table --steps 300 --starts 8   # a smoke run
    python experiments/real_scans.py --write-npz DIR        # the scans as NPZ, for a machine without open3d
    python experiments/real_scans.py --clouds-dir DIR --preset paper_grid_clean   # e.g. on the GPU

JSON: ``experiments/json/real_scans.json`` (and ``.md``). Real data: no SYNTHETIC label.
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))

import vger_jax  # noqa: E402, F401  (sets XLA flags before jax starts)

DATA = ROOT / "experiments" / "data" / "real_scans"
# name: (file, what it is, goal clearance in metres from every finite point)
SCANS = {
    "pcl_table": (
        "table_scene_mug_stereo_textured.pcd",
        "stereo, table top with a mug, 640x480 organised, 0.7-2.6 m deep",
        0.16,
    ),
    "pcl_office": ("office1.pcd", "Kinect, office, 640x480 organised, 1.8-5.4 m deep", 0.3),
}
DEFAULT_OUT = ROOT / "experiments" / "json" / "real_scans.json"
# policy: (vger rollout's --guidance, GuidanceConfig.metric_sides; None: no guidance)
POLICIES = {"guided": ("geodesic", "approach"), "guided_two_sided": ("geodesic", "both"), "paper": ("none", None)}


def choose_goals(finite: np.ndarray, n: int, clearance: float, seed: int) -> np.ndarray:
    """``n`` goals (n, 3) in free space the sensor saw: each on the line of sight from the
    sensor (the origin, the scans' VIEWPOINT) to a random scan point, at 20-90 % of its range,
    and at least ``clearance`` from every point of ``finite`` (cKDTree). Raises ValueError when
    10^5 candidates hold fewer than ``n``."""
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(seed)
    rays = finite[rng.integers(0, len(finite), 100_000)]
    candidates = rays * rng.uniform(0.2, 0.9, (len(rays), 1))
    d, _ = cKDTree(finite).query(candidates, k=1)
    ok = candidates[d >= clearance]
    if len(ok) < n:
        raise ValueError(f"only {len(ok)} of 10^5 candidates have clearance >= {clearance} m; asked for {n} goals")
    return ok[:n]


def cleaning_mask(cloud, prepared) -> np.ndarray:
    """Which finite rows of ``cloud`` the fit's cleaning keeps (bool over the finite rows), from
    ``prepared.kept_rows`` (``udf.train.prepare_points``: the rows its flying-pixel and
    sparse-point filters kept)."""
    rows = np.asarray(cloud.points, np.float64)
    finite = np.all(np.isfinite(rows), axis=1)
    return np.isin(np.flatnonzero(finite), prepared.kept_rows)


def behind_surface(x: np.ndarray, finite: np.ndarray, cone_deg: float = 0.3, margin: float = 0.02) -> np.ndarray:
    """Which points of ``x`` (B, 3) lie behind the measured surface as the sensor (the origin)
    saw it: farther along their line of sight than the nearest scan point within ``cone_deg``
    of that direction, by more than ``margin`` metres (unobserved space: behind a wall, inside
    a cabinet). A point with no scan point in its cone counts as not behind."""
    rng = np.linalg.norm(finite, axis=1)
    dirs = finite / rng[:, None]
    cos = np.cos(np.radians(cone_deg))
    out = np.zeros(len(x), bool)
    for i, xi in enumerate(np.asarray(x, np.float64)):
        r = np.linalg.norm(xi)
        near = dirs @ (xi / r) > cos
        out[i] = bool(near.any()) and r > rng[near].min() + margin
    return out


def _closest(trajectories: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Each trajectory's closest approach (B,) to ``points`` (metres); inf without points."""
    from vger_jax.metrics.trajectory import closest_approach

    if not len(points):
        return np.full(len(trajectories), np.inf)
    return np.asarray(closest_approach(trajectories, points))


def npz_copy(folder: Path, name: str) -> Path:
    """Where ``--write-npz`` puts scan ``name``'s NPZ copy in ``folder`` and ``--clouds-dir`` reads it."""
    return folder / Path(SCANS[name][0]).with_suffix(".npz").name


def resolve_preset(name: str) -> tuple[str, dict]:
    """(UDFConfig preset, overrides) of a preset name: one of ``UDFConfig``'s, or one of
    ``field_trust.PRESET_VARIANTS`` (e.g. ``paper_grid_clean``: the paper's recipe with the grid
    and ``quick``'s cleaning). ValueError naming both lists for any other."""
    from field_trust import PRESET_VARIANTS
    from vger_jax.udf import UDFConfig

    if name in PRESET_VARIANTS:
        base, overrides = PRESET_VARIANTS[name]
        return base, dict(overrides)
    try:
        UDFConfig.preset(name)
    except (KeyError, ValueError) as err:
        raise ValueError(
            f"unknown preset {name!r}: not a UDFConfig preset ({err}) nor one of {tuple(PRESET_VARIANTS)}"
        ) from err
    return name, {}


def scan_rows(name: str, args, work: Path) -> list[dict]:
    from vger_jax.cloud import load_cloud
    from vger_jax.commands.fit import fit_command
    from vger_jax.commands.rollout import rollout_command
    from vger_jax.policy import GoalUnreachableError, GuidanceConfig
    from vger_jax.policy.evaluation import (
        DEFAULT_ROBOT_RADIUS,
    )
    from vger_jax.udf import UDFConfig
    from vger_jax.udf.train import prepare_points

    file, what, goal_clearance = SCANS[name]
    path = DATA / file if args.clouds_dir is None else npz_copy(args.clouds_dir, name)
    cloud = load_cloud(path)
    rows_all = np.asarray(cloud.points, np.float64)
    finite = rows_all[np.all(np.isfinite(rows_all), axis=1)]
    base, overrides = resolve_preset(args.preset)
    config = UDFConfig.preset(base, **overrides, **({"steps": args.fit_steps} if args.fit_steps else {}))
    prepared = prepare_points(cloud, config)
    kept = prepared.transform.to_world(prepared.full)
    keep = cleaning_mask(cloud, prepared)
    dropped = finite[~keep]

    fit_dir = work / f"{name}_fit"
    t0 = time.perf_counter()
    metrics = fit_command(path, fit_dir, preset=base, steps=args.fit_steps, progress=False, **overrides)
    fit_s = time.perf_counter() - t0
    report = metrics["report"]
    safety = {k: _safety_cell(metrics, k) for k in ("safety", "safety_kept")}

    goals = choose_goals(finite, args.goals, goal_clearance, args.seed) if args.goals else np.zeros((0, 3))
    rows = [] if args.goals else [{"scan": name, "fit_only": True}]
    for gi, goal in enumerate(goals):
        for starts_in, policy_name in itertools.product(("box", "seen"), args.policies.split(",")):
            guidance, sides = POLICIES[policy_name]
            run_dir = work / f"{name}_goal{gi}_{starts_in}_{policy_name}"
            t1 = time.perf_counter()
            try:
                m = rollout_command(
                    fit_dir,
                    goal,
                    out=run_dir,
                    random_starts=args.starts,
                    starts_in=starts_in,
                    steps=args.steps,
                    seed=args.seed,
                    guidance=guidance,
                    guidance_config=None if sides is None else GuidanceConfig(metric_sides=sides),
                    cloud=cloud,
                    progress=False,
                )
            except GoalUnreachableError as err:
                rows.append(
                    {
                        "scan": name,
                        "goal_index": gi,
                        "goal": goal.tolist(),
                        "starts_from": starts_in,
                        "policy": policy_name,
                        "error": str(err),
                    }
                )
                print(f"{name} goal {gi}: unreachable: {err}", flush=True)
                continue
            traj = np.load(run_dir / "trajectories.npz")["trajectories"]
            to_all = np.asarray(m["per_trajectory"]["closest_cloud_approach"], np.float64)
            to_kept, to_dropped = _closest(traj, kept), _closest(traj, dropped)
            # the issue-15 protocol's feasible starts: true clearance >= the guidance's r
            r_world = float(m["policy"].get("r_world", 0.0)) if guidance == "geodesic" else None
            start_clear = _closest(traj[:, :1], finite)
            reached_each = np.asarray(m["per_trajectory"]["reached_step"]) >= 0
            radius = DEFAULT_ROBOT_RADIUS
            s = m["summary"]
            rows.append(
                {
                    "scan": name,
                    "goal_index": gi,
                    "goal": goal.tolist(),
                    "goal_clearance_m": goal_clearance,
                    "policy": policy_name,
                    "metric_sides": m["policy"]["metric_sides"],
                    "starts_from": starts_in,
                    "starts_in_used": m["starts_in"],
                    "start_source": m["start_source"],
                    "starts_behind_surface": int(
                        behind_surface(np.asarray(m["per_trajectory"]["start"]), finite).sum()
                    ),
                    "starts": int(m["num_starts"]),
                    "reached": float(s["reached_fraction"]),
                    "collided_by_field": float(s["collision_fraction"]),
                    "closest_all_m": float(to_all.min()),
                    "closest_kept_m": float(to_kept.min()),
                    "closest_dropped_m": float(to_dropped.min()),
                    "within_radius_all": float((to_all < radius).mean()),
                    "within_radius_kept": float((to_kept < radius).mean()),
                    "within_radius_dropped": float((to_dropped < radius).mean()),
                    "mean_path_ratio": s["mean_path_ratio"],
                    "start_clearance_m": start_clear.tolist(),
                    "reached_each": reached_each.tolist(),
                    "r_world": r_world,
                    "rollout_s": time.perf_counter() - t1,
                    "guidance": {k: m["timings_s"][k] for k in ("guidance_grid", "guidance_map")},
                }
            )
            r = rows[-1]
            print(
                f"{name} goal {gi} {starts_in:>4} starts {r['policy']:>6}: reached {100 * r['reached']:.0f} %, within {radius} m of "
                f"any point {100 * r['within_radius_all']:.0f} % / kept {100 * r['within_radius_kept']:.0f} % / "
                f"dropped {100 * r['within_radius_dropped']:.0f} %",
                flush=True,
            )
    for r in rows:
        if "error" in r or r.get("fit_only"):
            continue
        twin = next(
            (
                t
                for t in rows
                if t.get("r_world") and t["goal_index"] == r["goal_index"] and t["starts_from"] == r["starts_from"]
            ),
            None,
        )
        if twin is not None:
            clear = np.asarray(r["start_clearance_m"]) >= twin["r_world"]
            r["starts_clear_of_r"] = int(clear.sum())
            r["reached_clear_of_r"] = float(np.asarray(r["reached_each"])[clear].mean()) if clear.any() else None
    for r in rows:
        r.update(
            file=f"experiments/data/real_scans/{file}",
            what=what,
            preset=args.preset,
            fit_s=fit_s,
            fit_report_timings=report.get("timings"),
            n_finite=int(len(finite)),
            n_kept=int(len(kept)),
            n_dropped=int(len(dropped)),
            n_fitted=int(report.get("n_points", 0)),
            safety=safety,
        )
    return rows


def _safety_cell(metrics: dict, key: str) -> dict | None:
    """The fit's safety report ``key`` (``commands.fit.safety_report_of``) as counts and rates."""
    from vger_jax.commands.fit import safety_report_of

    report = safety_report_of(metrics, key)
    if report is None:
        return None
    names = ("n_false", "n_false_candidates", "n_phantom", "n_missed", "n_missed_candidates")
    cell = {
        k: getattr(report, k) for k in (*names, "worst_under_read", "worst_over_read", "scale", "n_reference_points")
    }
    cell.update(false_obstacle_rate=report.false_obstacle_rate, missed_obstacle_rate=report.missed_obstacle_rate)
    return cell


def markdown(rows: list[dict]) -> str:
    from _common import markdown_table

    fit_rows, seen = [], set()
    for r in rows:
        if r["scan"] in seen:
            continue
        seen.add(r["scan"])
        cells = []
        for key in ("safety", "safety_kept"):
            c = r["safety"][key]
            cells.append(
                "–"
                if c is None
                else f"{100 * c['false_obstacle_rate']:.2f} / {c['n_phantom']} / {100 * c['missed_obstacle_rate']:.2f}"
            )
        fit_rows.append(
            [r["scan"], r["n_finite"], r["n_kept"], r["n_dropped"], r["n_fitted"], f"{r['fit_s']:.0f}", *cells]
        )
    fits = markdown_table(
        [
            "scan",
            "finite points",
            "kept by cleaning",
            "dropped",
            "fitted |P|",
            "fit s",
            "vs every finite point: false % / phantoms / missed %",
            "vs kept points",
        ],
        fit_rows,
    )
    policy_rows = [
        [r["scan"], r["goal_index"], r["starts_from"], r["policy"], "goal unreachable (error)", "", "", "", "", "", ""]
        if "error" in r
        else [
            r["scan"],
            r["goal_index"],
            r["starts_from"],
            r["policy"],
            f"{r['starts_behind_surface']} / {r['starts']}",
            f"{100 * r['reached']:.1f}",
            f"{100 * r['collided_by_field']:.1f}",
            f"{r['closest_all_m']:.3f} / {r['closest_kept_m']:.3f} / {r['closest_dropped_m']:.3f}",
            f"{100 * r['within_radius_all']:.1f} / {100 * r['within_radius_kept']:.1f} / {100 * r['within_radius_dropped']:.1f}",
            "–" if r["mean_path_ratio"] is None else f"{r['mean_path_ratio']:.3f}",
            "–"
            if r.get("reached_clear_of_r") is None
            else f"{100 * r['reached_clear_of_r']:.1f} ({r['starts_clear_of_r']})",
        ]
        for r in rows
        if not r.get("fit_only")
    ]
    if not policy_rows:
        return fits + "\n"
    policies = markdown_table(
        [
            "scan",
            "goal",
            "starts",
            "policy",
            "starts behind the surface",
            "reached %",
            "collided (field) %",
            "closest m: all / kept / dropped",
            "within 0.02 m %: all / kept / dropped",
            "path / straight",
            "reached % from starts clear of r (how many)",
        ],
        policy_rows,
    )
    return fits + "\n\n" + policies + "\n"


def main(argv=None) -> dict:
    import tempfile

    from _common import environment, git_commit
    from vger_jax.storage import atomic_write_json, atomic_write_text

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scans", default=",".join(SCANS), help=f"comma-separated, of {tuple(SCANS)}")
    parser.add_argument(
        "--preset",
        default="quick",
        help="UDFConfig preset (default: vger fit's) or one of field_trust.py's variants, e.g. paper_grid_clean",
    )
    parser.add_argument("--fit-steps", type=int, default=None, help="override the preset's steps (smoke runs)")
    parser.add_argument("--goals", type=int, default=3, help="goals per scan (0: the fits alone, no rollouts)")
    parser.add_argument("--starts", type=int, default=64, help="random starts per goal")
    parser.add_argument(
        "--policies",
        default=",".join(POLICIES),
        help=f"comma-separated, of {tuple(POLICIES)}: guided (vger rollout's default: geodesic guidance, the "
        "metric on approach only), guided_two_sided (the same guidance under the paper's two-sided metric), "
        "paper (--guidance none)",
    )
    parser.add_argument("--steps", type=int, default=1000, help="rollout steps (vger rollout's default)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--machine", default="", help="where it runs, for the record")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    parser.add_argument("--work", type=Path, default=None, help="folder for the fits and rollouts (default: temporary)")
    parser.add_argument(
        "--clouds-dir",
        type=Path,
        default=None,
        help="read each scan from DIR/<name>.npz (written by --write-npz) instead of its PCD: for machines "
        "without open3d, e.g. the GPU machine",
    )
    parser.add_argument(
        "--write-npz",
        type=Path,
        default=None,
        metavar="DIR",
        help="write each scan as an organised NPZ into DIR (for --clouds-dir) and stop",
    )
    args = parser.parse_args(argv)
    try:
        resolve_preset(args.preset)
    except ValueError as err:
        parser.error(str(err))
    if args.goals < 0:
        parser.error(f"--goals must be >= 0, got {args.goals}")
    for name in args.scans.split(","):
        if name not in SCANS:
            parser.error(f"unknown scan {name!r}; choose from {tuple(SCANS)}")
    if args.write_npz is not None:
        from vger_jax.cloud import load_cloud, save_cloud

        for name in args.scans.split(","):
            target = npz_copy(args.write_npz, name)
            cloud = load_cloud(DATA / SCANS[name][0])
            save_cloud(target, cloud)
            print(f"wrote {target} ({cloud.grid} grid)")
        return {"written": str(args.write_npz)}
    payload = {
        "data": "REAL scans: Point Cloud Library test data (experiments/data/real_scans/README.md)",
        "machine": args.machine,
        "commit": git_commit(),
        "environment": environment(),
        "settings": {k: v for k, v in vars(args).items() if k not in ("out", "work")},
        "rows": [],
    }
    with tempfile.TemporaryDirectory() as tmp:
        work = args.work or Path(tmp)
        for name in args.scans.split(","):
            payload["rows"] += scan_rows(name, args, work)
            atomic_write_json(args.out, payload)
            atomic_write_text(args.out.with_suffix(".md"), markdown(payload["rows"]))
    print(markdown(payload["rows"]))
    return payload


if __name__ == "__main__":
    main()
