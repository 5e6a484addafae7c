"""Trajectory table (the paper's normalised-DFD table, on the synthetic scenes).

    python experiments/trajectory_table.py --out results/trajectories                    # full (CPU: UDF preset "quick")
    python experiments/trajectory_table.py --out results/trajectories --udf-preset paper # the paper's 16 000 steps
    python experiments/trajectory_table.py --out /tmp/traj --quick --scenes table        # tests
    python experiments/trajectory_table.py --out results/traj_paper --preset paper       # paper protocol, 3 seeds

For each scene and each structure — the single-view baseline (smeared depth), single-view
exact depth, multi-view fusion of K = 10 frames, and the ground-truth points themselves — two
distance fields are built: the SIREN UDF fitted by ``vger_jax.udf.fit_udf`` ("udf"), and
the exact distance to the same |P| points ("cloud", what a perfect fit would give). The metric
policy is rolled out on each from jittered copies of the scene's starts and compared with
the rollouts on the exact geometry: discrete Fréchet distance / |start - goal|, success
(goal reached without entering the true solid) and collision rates.
Writes trajectories.json, trajectories.md, trajectories_<scene>.npz and PNG figures. SYNTHETIC.

``--preset paper``: the paper's protocol at its UDF recipe (``UDFConfig.paper`` with the
project's far queries, ``far_fraction`` 0.25, unless ``--udf-far 0``), seeds 0 1 2 (``--seeds``),
structures ground truth / fusion (VGER) / smeared single view (DA-V2 stand-in) (``--baselines``:
also the VGGT and DUSt3R single-view stand-ins); DFD against the exact-geometry rollouts and
against the rollouts on the ground-truth structure's UDF; bootstrap 95 % intervals; the paper's
Table 2 beside. Same files and summary as ``gpu_paper.part_paper_experiments`` (which does this
on a GPU without open3d, from ``make_paper_clouds.py``'s NPZ): ``paper/trajectories_<scene>_s<seed>.json``,
``paper/trajectories_paper.json`` and ``.md``. At 16 000 steps a fit takes ~40 min on a 2-core CPU.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import vger_jax  # noqa: E402,F401  (sets XLA flags before jax starts)

# isort: split

import numpy as np  # noqa: E402

from _common import (  # noqa: E402
    SYNTHETIC_BANNER,
    Stopwatch,
    environment,
    git_commit,
    markdown_table,
    save_world_trajectories,
    write_results,
)

FIELD_KINDS = {"udf": "SIREN UDF fit", "cloud": "exact distance to |P| points of the cloud"}


def main(argv=None) -> dict:
    from vger_jax.evaluation import scene_suite as bench
    from vger_jax.scenes import SCENE_NAMES
    from vger_jax.udf import UDFConfig

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="results folder")
    parser.add_argument(
        "--quick", action="store_true", help="tiny images, a tiny UDF, short rollouts (the tests' setting)"
    )
    parser.add_argument("--scenes", nargs="+", default=list(SCENE_NAMES), choices=SCENE_NAMES)
    parser.add_argument("--fields", nargs="+", default=list(FIELD_KINDS), choices=list(FIELD_KINDS))
    parser.add_argument(
        "--udf-preset",
        default="quick",
        choices=["quick", "paper"],
        help="UDFConfig preset for the full run (quick: |P| = 4000, 1200 steps; paper: 10 000, 16 000)",
    )
    parser.add_argument("--udf-steps", type=int, default=None, help="override the UDF's total steps")
    parser.add_argument("--udf-points", type=int, default=None, help="override the UDF's |P| (paper: 10 000)")
    parser.add_argument(
        "--cloud-points", type=int, default=None, help="points of the 'cloud' field (default: the UDF's |P|)"
    )
    parser.add_argument("--no-figures", action="store_true")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--preset", default="default", choices=["default", "paper"])
    parser.add_argument("--seeds", type=int, nargs="+", default=None, help="--preset paper: seeds (default 0 1 2)")
    parser.add_argument("--baselines", action="store_true", help="--preset paper: + VGGT/DUSt3R single-view stand-ins")
    parser.add_argument("--udf-far", type=float, default=0.25, choices=[0.0, 0.25], help="--preset paper: far_fraction")
    args = parser.parse_args(argv)
    if args.preset == "paper":
        return paper_preset(args)
    watch = Stopwatch()
    commit = git_commit()  # now, not at the end: others may commit while this runs

    if args.quick:
        settings = bench.BenchmarkSettings.quick(seed=args.seed)
        traj_settings = bench.TrajectorySettings.quick(seed=args.seed)
        udf_config = UDFConfig.quick(
            n_points=1000, surface_batch=500, width=64, epochs_per_lr=10, steps_per_chunk=20, seed=args.seed
        )
    else:
        settings = bench.BenchmarkSettings(seed=args.seed)
        traj_settings = bench.TrajectorySettings(seed=args.seed)
        udf_config = UDFConfig.preset(args.udf_preset, seed=args.seed)
    if args.udf_steps is not None:
        udf_config = udf_config.replace(steps=args.udf_steps)
    if args.udf_points is not None:
        udf_config = udf_config.replace(n_points=args.udf_points)
    structures = list(bench.METHODS) + [bench.GROUND_TRUTH]
    cloud_points = args.cloud_points or udf_config.n_points

    results: dict = {}
    for name in args.scenes:
        scene_watch = Stopwatch()
        case = bench.prepare_case(name, settings)
        clouds = {m: bench.reconstruct(case, m, settings).points for m in bench.METHODS}
        clouds[bench.GROUND_TRUTH] = case.reference
        fields, fits = {}, {}
        for structure in structures:
            if "udf" in args.fields:
                fields[f"{structure}/udf"], fits[structure] = bench.udf_field(
                    case, clouds[structure], udf_config, source=f"{name}: {structure}"
                )
            if "cloud" in args.fields:
                fields[f"{structure}/cloud"] = bench.cloud_field(case, clouds[structure], cloud_points, seed=args.seed)
        evaluation = bench.evaluate_trajectories(case, fields, traj_settings)
        row = {
            "tasks": list(case.scene.task_names),
            "task_of_start": evaluation["task"].tolist(),
            "starts_world": case.similarity.to_world(evaluation["starts"]).tolist(),
            "goals_world": case.similarity.to_world(evaluation["goals"]).tolist(),
            "fields": {},
        }
        for label in ["exact"] + list(fields):
            e = evaluation[label]
            row["fields"][label] = {
                "normalized_dfd_mean": float(np.mean(e["normalized_dfd"])),
                "normalized_dfd_per_task": [
                    float(np.mean(e["normalized_dfd"][evaluation["task"] == t]))
                    for t in range(len(case.scene.task_names))
                ],
                "success_rate": float(np.mean(e["success"])),
                "collision_rate": float(np.mean(e["collided"])),
                "reached_rate": float(np.mean(e["reached"])),
                "min_clearance": float(np.min(e["clearance"])),
                "normalized_dfd": e["normalized_dfd"].tolist(),
            }
        row["udf_fits"] = {
            s: {
                "wall_s": f["wall_s"],
                "final_loss": f["final_loss"],
                "n_points": f["n_points"],
                "timings": f["timings"],
            }
            for s, f in fits.items()
        }
        row["wall_s"] = scene_watch()
        results[name] = row
        save_world_trajectories(args.out / f"trajectories_{case.scene.name}.npz", case, evaluation)
        if not args.no_figures:
            _figures(args.out, case, clouds, evaluation, args.fields)
        summary = ", ".join(
            f"{k} {v['normalized_dfd_mean']:.3f}/{v['success_rate']:.2f}" for k, v in row["fields"].items()
        )
        print(f"{name} ({row['wall_s']:.0f} s): DFD/success {summary}", flush=True)

    payload = {
        "experiment": "trajectory_table",
        "synthetic": True,
        "note": SYNTHETIC_BANNER,
        "commit": commit,
        "mode": "quick" if args.quick else "full",
        "settings": settings.to_dict(),
        "trajectory_settings": traj_settings.to_dict(),
        "udf_config": udf_config.to_dict(),
        "udf_steps": udf_config.total_steps,
        "cloud_points": cloud_points,
        "policy": "vger_jax.policy.make_policy defaults (k = 20, beta = 100, eps = 1e-8, goal attractor gain 1, speed 1), "
        "ground truth's [-1, 1] frame, Euler",
        "structures": {**bench.METHODS, bench.GROUND_TRUTH: "the ground-truth points themselves"},
        "field_kinds": {k: FIELD_KINDS[k] for k in args.fields},
        "results": results,
        "environment": environment(),
        "wall_s": watch(),
    }
    write_results(args.out, "trajectories", payload, _markdown(payload))
    print(f"wrote {args.out}/trajectories.json and .md in {payload['wall_s']:.1f} s")
    return payload


def paper_preset(args) -> dict:
    """The paper's protocol (see the module docstring); resumable per (scene, seed)."""
    import gpu_paper
    from make_paper_clouds import DEFAULT_STRUCTURES, STAND_INS, reconstruct_structure
    from vger_jax.cloud import PointCloud
    from vger_jax.evaluation import scene_suite as bench
    from vger_jax.udf import fit_udf

    watch = Stopwatch()
    out = args.out / "paper"
    out.mkdir(parents=True, exist_ok=True)
    seeds = args.seeds or [0, 1, 2]
    structures = list(DEFAULT_STRUCTURES) + (list(STAND_INS) if args.baselines else [])
    template = gpu_paper.recipe(args.quick, nn_backend="auto")
    if args.udf_steps is not None:
        template = template.replace(steps=args.udf_steps)
    if args.udf_points is not None:
        template = template.replace(n_points=args.udf_points)
    traj = bench.TrajectorySettings.quick() if args.quick else bench.TrajectorySettings()
    for seed in seeds:
        settings = (bench.BenchmarkSettings.quick if args.quick else bench.BenchmarkSettings)(seed=seed)
        for name in args.scenes:
            path = out / f"trajectories_{name}_s{seed}.json"
            if path.exists():
                continue
            t0 = Stopwatch()
            case = bench.prepare_case(name, settings)
            rows = {}
            for m in structures:
                cfg = template.replace(seed=seed, far_fraction=args.udf_far)
                fit = fit_udf(
                    PointCloud(points=reconstruct_structure(case, m, settings), source=f"{name}: {m}"),
                    cfg,
                    progress=False,
                )
                points_n = fit.transform.to_normalized(fit.training_points.astype(np.float64)).astype(np.float32)
                job = gpu_paper.FitJob(
                    f"{name}/{m}/seed{seed}",
                    points_n,
                    fit.transform.center,
                    fit.transform.scale,
                    seed,
                    cfg.output,
                    cfg.far_fraction,
                )
                info = {
                    "finite": bool(np.all(np.isfinite(fit.history))),
                    "losses": gpu_paper.loss_summary(fit.history),
                    "timings": fit.report["timings"],
                    "n_points": int(len(points_n)),
                }
                rows[m] = (fit.udf, info, job)
            arrays = {
                f"s{seed}/gt_center": np.asarray(case.similarity.center),
                f"s{seed}/gt_scale": np.asarray(case.similarity.scale),
            }
            payload = gpu_paper._scene_rollouts(
                name, seed, arrays, rows, traj, template.replace(far_fraction=args.udf_far)
            )
            payload["wall_s"] = t0()
            gpu_paper._write(path, payload)
            print(
                f"{name} seed {seed}: "
                + ", ".join(
                    f"{k} {np.mean(v.get('dfd_vs_ground_truth_udf', [np.nan])):.3f}"
                    for k, v in payload["fields"].items()
                )
                + f" ({payload['wall_s']:.0f} s)",
                flush=True,
            )
    summary = gpu_paper.summarize_paper(out, structures)
    summary.update(
        recipe=template.replace(far_fraction=args.udf_far).to_dict(),
        wall_s=watch(),
        not_run=[],
        failed=[],
        mode="quick" if args.quick else "full",
    )
    gpu_paper._write(out / "trajectories_paper.json", summary)
    gpu_paper._write_text(out / "trajectories_paper.md", gpu_paper.paper_markdown(summary))
    print(f"wrote {out}/trajectories_paper.json and .md in {summary['wall_s']:.0f} s")
    return summary


def _markdown(payload: dict) -> str:
    results = payload["results"]
    scenes = list(results)
    labels = [k for k in next(iter(results.values()))["fields"] if k != "exact"]
    t, u = payload["trajectory_settings"], payload["udf_config"]
    text = [
        f"# Trajectories: normalised discrete Fréchet distance to the exact-geometry rollout ({payload['mode']} mode)\n",
        f"{payload['note']}\n",
        f"Commit {payload['commit']}. Policy: {payload['policy']}; {t['steps']} steps of dt = {t['dt']}, "
        f"goal tolerance {t['goal_tolerance']}, {t['starts_per_task']} starts per task (jitter {t['start_jitter']}). "
        f"UDF: |P| = {u['n_points']}, |B_s| = {u['surface_batch']}, width {u['width']}, {payload['udf_steps']} steps; "
        f"cloud field: {payload['cloud_points']} points. "
        f"Fields: " + "; ".join(f"'{k}' = {v}" for k, v in payload["field_kinds"].items()) + ". "
        f"Wall time {payload['wall_s']:.0f} s.\n",
        "## Normalised DFD (mean over starts; lower is better)\n",
    ]

    def name(label):
        structure, kind = label.split("/")
        return f"{payload['structures'][structure]} — {kind}"

    rows = [[name(k)] + [results[s]["fields"][k]["normalized_dfd_mean"] for s in scenes] for k in labels]
    text.append(markdown_table(["structure — field"] + scenes, rows))
    text.append(
        "\n## Success / collision rate (exact geometry: "
        + ", ".join(f"{s} {results[s]['fields']['exact']['success_rate']:.2f}" for s in scenes)
        + " success)\n"
    )
    rows = [
        [name(k)]
        + [
            f"{results[s]['fields'][k]['success_rate']:.2f} / {results[s]['fields'][k]['collision_rate']:.2f}"
            for s in scenes
        ]
        for k in labels
    ]
    text.append(markdown_table(["structure — field"] + scenes, rows))
    return "\n".join(text)


def _figures(out: Path, case, clouds: dict, evaluation: dict, kinds) -> None:
    from vger_jax.viz.scene_figures import save_figure, trajectories_figure

    sim = case.similarity
    exact = sim.to_world(evaluation["exact"]["trajectories"])
    starts, goals = sim.to_world(evaluation["starts"]), sim.to_world(evaluation["goals"])
    bounds = (case.scene.bounds_min, case.scene.bounds_max)
    titles = {
        "single_smeared": "single view, smeared depth",
        "single_exact": "single view, exact depth",
        "fusion": "multi-view fusion",
        "ground_truth": "ground-truth points",
    }
    for kind in kinds:
        panels = {
            f"{titles[s]} ({kind})": (clouds[s], sim.to_world(evaluation[f"{s}/{kind}"]["trajectories"]))
            for s in titles
        }
        fig = trajectories_figure(
            panels, exact, starts, goals, bounds, f"{case.scene.name}: policy rollouts on each structure"
        )
        save_figure(fig, out / f"{case.scene.name}_trajectories_{kind}.png")


if __name__ == "__main__":
    main()
