"""Uncertainty table: the plain and the uncertainty-aware policy under controlled hallucination.

    python experiments/uncertainty_table.py --out results/uncertainty_table               # full (CPU, cloud field)
    python experiments/uncertainty_table.py --out results/uncertainty_udf --field udf      # SIREN UDF fits (slow)
    python experiments/uncertainty_table.py --out results/uncertainty_quick --quick --scenes cabinet   # tests

For each scene the rendered video's K = 10 frames are fused by ``HallucinatingFusion``
(``vger_jax.uncertainty``): exact depth, corrupted in the frames far from the input view —
geometry missing, displaced or phantom, at severity none / mild / severe — and
confidence-filtered with the default threshold. Per-point uncertainty (model confidence and
the frame's angle from the input view) is carried through the subsample to |P| points; the
distance field is the exact distance to those points ("cloud": what a perfect UDF fit would
give) or a SIREN UDF fitted to them ("udf"). The paper's policy (r = 0) and the
uncertainty-aware one (f_eff = f - r u(x), r > 0) are rolled out from the scene's jittered
starts and compared with the rollouts on the exact geometry: collision with the true solid,
success, path length and normalised discrete Fréchet distance. Writes uncertainty.json,
uncertainty.md, uncertainty_<scene>.npz and PNG figures. SYNTHETIC.
"""

from __future__ import annotations

import argparse
import dataclasses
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

MODES = ("missing", "displaced", "phantom")
FIELD_KINDS = {"cloud": "exact distance to the |P| points", "udf": "SIREN UDF fitted to the |P| points"}
PLAIN = "r=0"


def _policies(radii) -> list[tuple[str, str, float]]:
    """(label, kind, r): the paper's policy, f - r u(x) for each r, and the control f - r
    (a uniform margin, u = 1 everywhere) for each r."""
    return (
        [(PLAIN, "plain", 0.0)]
        + [(f"u r={r:g}", "u", r) for r in radii]
        + [(f"uniform r={r:g}", "uniform", r) for r in radii]
    )


def main(argv=None) -> dict:
    from vger_jax.evaluation import scene_suite as bench
    from vger_jax.host.hallucination import SEVERITIES, HallucinatingFusion
    from vger_jax.host.interface import filter_by_confidence, subsample_frames
    from vger_jax.metrics.trajectory import path_length
    from vger_jax.policy import point_cloud_distance
    from vger_jax.scenes import SCENE_NAMES
    from vger_jax.udf import UDFConfig
    from vger_jax.uncertainty import (
        UncertaintyConfig,
        constant_uncertainty,
        inflate,
        point_uncertainty,
        prepare_uncertain_cloud,
        uncertainty_field,
    )

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="results folder")
    parser.add_argument(
        "--quick", action="store_true", help="tiny images, few points, short rollouts (the tests' setting)"
    )
    parser.add_argument("--scenes", nargs="+", default=list(SCENE_NAMES), choices=SCENE_NAMES)
    parser.add_argument("--modes", nargs="+", default=list(MODES), choices=list(MODES) + ["all"])
    parser.add_argument("--severities", nargs="+", default=list(SEVERITIES), choices=list(SEVERITIES))
    parser.add_argument(
        "--radii",
        type=float,
        nargs="+",
        default=[0.05, 0.1],
        help="inflation radii r > 0 to compare with the paper's r = 0, normalised units",
    )
    parser.add_argument(
        "--bandwidth", type=float, default=UncertaintyConfig.bandwidth, help="kernel width of u(x), normalised units"
    )
    parser.add_argument("--field", default="cloud", choices=list(FIELD_KINDS))
    parser.add_argument("--points", type=int, default=None, help="|P| (default 10 000, the paper's; --quick 1000)")
    parser.add_argument(
        "--u-points",
        type=int,
        default=None,
        help="points of the kernel field u(x), drawn from the |P| (default 2000; --quick 500)",
    )
    parser.add_argument("--udf-steps", type=int, default=None, help="override the UDF's total steps (--field udf)")
    parser.add_argument("--no-figures", action="store_true")
    parser.add_argument(
        "--seed", type=int, default=0, help="seed of the starts' jitter, subsampling and the hallucinations"
    )
    args = parser.parse_args(argv)
    if any(r <= 0 for r in args.radii):
        parser.error(f"--radii must be > 0 (r = 0, the paper's policy, is always run); got {args.radii}")
    watch = Stopwatch()
    commit = git_commit()  # now, not at the end: others may commit while this runs

    if args.quick:
        settings = bench.BenchmarkSettings.quick(seed=args.seed)
        traj_settings = bench.TrajectorySettings.quick(seed=args.seed)
        n_points = args.points or 1000
        u_points = args.u_points or 500
        udf_config = UDFConfig.quick(
            n_points=n_points, surface_batch=500, width=64, epochs_per_lr=10, steps_per_chunk=20, seed=args.seed
        )
    else:
        settings = bench.BenchmarkSettings(seed=args.seed)
        traj_settings = bench.TrajectorySettings(seed=args.seed)
        n_points = args.points or 10_000
        u_points = args.u_points or 2000
        udf_config = UDFConfig.quick(n_points=n_points, seed=args.seed)
    if args.udf_steps is not None:
        udf_config = udf_config.replace(steps=args.udf_steps)
    ucfg = UncertaintyConfig(bandwidth=args.bandwidth)
    radii = sorted(set(args.radii))
    policies = _policies(radii)
    labels = [p[0] for p in policies]
    # The severity "none" is the same exact fusion for every mode: run it once.
    conditions = [("none", "none")] if "none" in args.severities else []
    conditions += [(m, s) for m in args.modes for s in args.severities if s != "none"]

    results: dict = {}
    for name in args.scenes:
        scene_watch = Stopwatch()
        case = bench.prepare_case(name, settings)
        frames = subsample_frames(case.video, settings.k_frames)
        sim = case.similarity
        fields, clouds, row_conditions, aliases = {}, {}, {}, {}
        for mode, severity in conditions:
            key = f"{mode}/{severity}"
            model = HallucinatingFusion(
                case.scene, mode="displaced" if mode == "none" else mode, severity=SEVERITIES[severity], seed=args.seed
            )
            recon, corrupted = model.reconstruct_with_report(frames)
            if mode != "none" and max(corrupted["strength"]) == 0 and "none/none" in row_conditions:
                # No frame is far enough from the input view to hallucinate (the office's
                # forward-facing path): the exact fusion again, so its rollouts are reused.
                aliases[key] = "none/none"
                clouds[key] = clouds["none/none"]
                row_conditions[key] = {
                    **row_conditions["none/none"],
                    "mode": mode,
                    "severity": severity,
                    "severity_value": SEVERITIES[severity],
                    "same_as": "none/none",
                }
                continue
            recon = filter_by_confidence(recon)
            u = point_uncertainty(recon, ucfg)
            pts_own, u_sub, own_sim, _ = prepare_uncertain_cloud(
                recon.points, u, n_points=n_points, seed=args.seed, source=f"{name}: {key}"
            )
            world = own_sim.to_world(pts_own.astype(np.float64))
            pts_n = sim.to_normalized(world).astype(np.float32)
            if args.field == "cloud":
                base = point_cloud_distance(pts_n)
                fit = None
            else:
                base, fit = bench.udf_field(case, world.astype(np.float32), udf_config, source=f"{name}: {key}")
            # u(x) is smooth at the kernel's width, so a uniform share of the |P| points carries it.
            pick = np.random.default_rng(args.seed).permutation(len(pts_n))[:u_points]
            u_field = uncertainty_field(pts_n[pick], u_sub[pick], ucfg.bandwidth)
            margin = constant_uncertainty(1.0)
            for label, kind, r in policies:
                fields[f"{key}/{label}"] = (
                    base if kind == "plain" else inflate(base, u_field if kind == "u" else margin, r)
                )
            clouds[key] = (world, u_sub)
            row_conditions[key] = {
                "mode": mode,
                "severity": severity,
                "severity_value": SEVERITIES[severity],
                "n_points_fused": int(len(recon)),
                "n_points_field": int(len(pts_n)),
                "corrupted": {k: v for k, v in corrupted.items() if k != "strength"},
                "frame_strength": corrupted["strength"],
                "u_mean": float(np.mean(u_sub)),
                "u_quantiles": np.quantile(u_sub, [0.1, 0.5, 0.9]).tolist(),
                **_geometry_error(case, recon.points),
                **({"udf_fit": {"wall_s": fit["wall_s"], "final_loss": fit["final_loss"]}} if fit else {}),
            }
        evaluation = bench.evaluate_trajectories(case, fields, traj_settings)
        exact_length = np.asarray(path_length(evaluation["exact"]["trajectories"]))
        row = {
            "tasks": list(case.scene.task_names),
            "task_of_start": evaluation["task"].tolist(),
            "exact": _summary(evaluation["exact"], exact_length, exact_length),
            "conditions": row_conditions,
        }
        for key in row_conditions:
            row_conditions[key]["policies"] = {}
            for label in labels:
                e = evaluation[f"{aliases.get(key, key)}/{label}"]
                length = np.asarray(path_length(e["trajectories"]))
                row_conditions[key]["policies"][label] = _summary(e, length, exact_length)
        row["wall_s"] = scene_watch()
        results[name] = row
        for key, source in aliases.items():
            for label in labels:
                evaluation[f"{key}/{label}"] = evaluation[f"{source}/{label}"]
        save_world_trajectories(args.out / f"uncertainty_{case.scene.name}.npz", case, evaluation)
        if not args.no_figures:
            _scene_figure(
                args.out,
                case,
                clouds,
                evaluation,
                conditions,
                [PLAIN] + [f"u r={r:g}" for r in radii] + [f"uniform r={radii[-1]:g}"],
            )
        plain = {
            k: (v["policies"][PLAIN]["collision_rate"], v["policies"][f"u r={radii[-1]:g}"]["collision_rate"])
            for k, v in row_conditions.items()
        }
        print(
            f"{name} ({row['wall_s']:.0f} s): collision rate r=0 -> u r={radii[-1]:g}: "
            + ", ".join(f"{k} {a:.2f}->{b:.2f}" for k, (a, b) in plain.items()),
            flush=True,
        )

    payload = {
        "experiment": "uncertainty_table",
        "synthetic": True,
        "note": SYNTHETIC_BANNER + " The hallucinations are a seeded synthetic model (vger_jax.uncertainty."
        "HallucinatingFusion), not the behaviour of any video model.",
        "commit": commit,
        "mode": "quick" if args.quick else "full",
        "settings": settings.to_dict(),
        "trajectory_settings": traj_settings.to_dict(),
        "uncertainty_config": ucfg.to_dict(),
        "hallucination_model": {
            f.name: f.default
            for f in dataclasses.fields(HallucinatingFusion)
            if f.name not in ("scene", "mode", "severity")
        },
        "field": args.field,
        "field_description": FIELD_KINDS[args.field],
        "n_points": n_points,
        "u_points": u_points,
        **({"udf_config": udf_config.to_dict(), "udf_steps": udf_config.total_steps} if args.field == "udf" else {}),
        "radii": radii,
        "policies": {
            label: (
                "the paper's policy"
                if kind == "plain"
                else f"f - {r:g} u(x)"
                if kind == "u"
                else f"f - {r:g} (uniform margin, control)"
            )
            for label, kind, r in policies
        },
        "conditions": [f"{m}/{s}" for m, s in conditions],
        "policy": "vger_jax.policy.make_policy defaults (k = 20, beta = 100, eps = 1e-8, goal attractor gain 1, speed 1) on "
        "f_eff = f - r u(x) (r = 0: the paper's policy), ground truth's [-1, 1] frame, Euler",
        "results": results,
        "aggregate": _aggregate(results, [f"{m}/{s}" for m, s in conditions], labels),
        "environment": environment(),
        "wall_s": watch(),
    }
    write_results(args.out, "uncertainty", payload, _markdown(payload))
    if not args.no_figures:
        _summary_figure(args.out, payload)
    print(f"wrote {args.out}/uncertainty.json and .md in {payload['wall_s']:.1f} s")
    return payload


def _geometry_error(case, points: np.ndarray) -> dict:
    """How wrong the fused points are, in the ground truth's normalised units: accuracy (mean
    distance of the points to the true surface), the share of points farther than 0.02 from
    it, and completeness (mean distance from the ground-truth sample to the points)."""
    from scipy.spatial import cKDTree

    scale = case.similarity.scale
    to_surface = np.abs(case.scene.signed_distance(points)) / scale
    tree = cKDTree(np.asarray(points, np.float64))
    completeness = tree.query(np.asarray(case.reference, np.float64))[0] / scale
    return {
        "accuracy": float(np.mean(to_surface)),
        "off_surface_fraction": float(np.mean(to_surface > 0.02)),
        "completeness": float(np.mean(completeness)),
    }


def _summary(e: dict, length: np.ndarray, exact_length: np.ndarray) -> dict:
    return {
        "collision_rate": float(np.mean(e["collided"])),
        "success_rate": float(np.mean(e["success"])),
        "reached_rate": float(np.mean(e["reached"])),
        "normalized_dfd_mean": float(np.mean(e["normalized_dfd"])),
        "path_length_mean": float(np.mean(length)),
        "path_length_ratio_mean": float(np.mean(length / np.maximum(exact_length, 1e-9))),
        "min_clearance": float(np.min(e["clearance"])),
        "clearance": e["clearance"].tolist(),
        "collided": e["collided"].tolist(),
        "success": e["success"].tolist(),
        "normalized_dfd": e["normalized_dfd"].tolist(),
        "path_length": length.tolist(),
    }


def _aggregate(results: dict, conditions: list[str], labels: list[str]) -> dict:
    """Means over scenes of the per-scene rates, per condition and policy."""
    keys = ("collision_rate", "success_rate", "normalized_dfd_mean", "path_length_ratio_mean")
    out = {}
    for c in conditions:
        out[c] = {}
        for label in labels:
            rows = [results[s]["conditions"][c]["policies"][label] for s in results]
            out[c][label] = {k: float(np.mean([r[k] for r in rows])) for k in keys}
            out[c][label]["min_clearance"] = float(np.min([r["min_clearance"] for r in rows]))
    return out


def _markdown(payload: dict) -> str:
    agg, results = payload["aggregate"], payload["results"]
    labels = list(payload["policies"])
    scenes = list(results)
    t, u = payload["trajectory_settings"], payload["uncertainty_config"]
    text = [
        f"# Uncertainty-aware policy under controlled hallucination ({payload['mode']} mode)\n",
        f"{payload['note']}\n",
        f"Commit {payload['commit']}. Field: {payload['field_description']}, |P| = {payload['n_points']}. "
        f"u(x): Gaussian-kernel regression of the per-point u of {payload['u_points']} of the |P| points, bandwidth "
        f"{u['bandwidth']}; per-point u = noisy-or of "
        f"{u['confidence_weight']} x (1 - confidence) and {u['frame_weight']} x (view angle / {u['full_angle_deg']} deg). "
        f"Policy: {payload['policy']}; {t['steps']} steps of dt = {t['dt']}, goal tolerance {t['goal_tolerance']}, "
        f"{t['starts_per_task']} starts per task. Scenes: {', '.join(scenes)}. Wall time {payload['wall_s']:.0f} s.\n",
        f"## Mean over the {len(scenes)} scenes (collision and success: rate of rollouts; DFD to the exact-geometry "
        "rollout / |start - goal|; path length / the exact-geometry rollout's)\n",
    ]
    rows = []
    for c, per in agg.items():
        for label in labels:
            a = per[label]
            rows.append(
                [
                    c,
                    label,
                    a["collision_rate"],
                    a["success_rate"],
                    a["path_length_ratio_mean"],
                    a["normalized_dfd_mean"],
                    a["min_clearance"],
                ]
            )
    text.append(
        markdown_table(
            ["hallucination", "policy", "collision", "success", "path length ratio", "normalised DFD", "min clearance"],
            rows,
        )
    )
    text.append("\n## Per scene: collision / success rate\n")
    rows = []
    for c in agg:
        for label in labels:
            cells = []
            for s in scenes:
                p = results[s]["conditions"][c]["policies"][label]
                cells.append(f"{p['collision_rate']:.2f} / {p['success_rate']:.2f}")
            rows.append([c, label] + cells)
    text.append(markdown_table(["hallucination", "policy"] + scenes, rows))
    text.append("\n## Per scene: how wrong the fused cloud is (accuracy / completeness, normalised units; mean u)\n")
    rows = [
        [c]
        + [
            f"{results[s]['conditions'][c]['accuracy']:.4f} / {results[s]['conditions'][c]['completeness']:.4f}; "
            f"{results[s]['conditions'][c]['u_mean']:.2f}"
            for s in scenes
        ]
        for c in agg
    ]
    text.append(markdown_table(["hallucination"] + scenes, rows))
    return "\n".join(text)


def _scene_figure(out: Path, case, clouds: dict, evaluation: dict, conditions, labels) -> None:
    """Rows: the most severe condition of each mode (and none); columns: the policies. The
    cloud is coloured by u, rollouts in colour, exact-geometry rollouts dashed."""
    from matplotlib.figure import Figure

    from vger_jax.viz.scene_figures import SYNTHETIC_NOTE, save_figure

    severest = {}
    for mode, severity in conditions:
        severest[mode] = severity  # conditions are listed in increasing severity
    rows = list(severest.items())
    sim = case.similarity
    exact = sim.to_world(evaluation["exact"]["trajectories"])
    starts, goals = sim.to_world(evaluation["starts"]), sim.to_world(evaluation["goals"])
    lo, hi = case.scene.bounds_min, case.scene.bounds_max
    rng = np.random.default_rng(0)
    # Seen from the far side (where the hallucinations are), obliquely: the input camera's
    # azimuth about the look-at point, turned by 140 degrees.
    eye = np.asarray(case.scene.input_eye) - np.asarray(case.scene.look_at)
    azimuth = float(np.degrees(np.arctan2(eye[1], eye[0]))) + 140.0
    fig = Figure(figsize=(4.2 * len(labels), 4.0 * len(rows)))
    for i, (mode, severity) in enumerate(rows):
        key = f"{mode}/{severity}"
        world, u = clouds[key]
        pick = rng.choice(len(world), min(len(world), 5000), replace=False)
        for j, label in enumerate(labels):
            e = evaluation[f"{key}/{label}"]
            ax = fig.add_subplot(len(rows), len(labels), i * len(labels) + j + 1, projection="3d")
            ax.scatter(
                *world[pick].T,
                c=u[pick],
                cmap="viridis",
                vmin=0,
                vmax=1,
                s=1.5,
                alpha=0.6,
                depthshade=False,
                linewidths=0,
            )
            tr = sim.to_world(e["trajectories"])
            for b in range(len(tr)):
                ax.plot(*exact[b].T, color="k", lw=0.7, ls="--")
                ax.plot(*tr[b].T, color="tab:red" if e["collided"][b] else "tab:blue", lw=1.4)
            ax.scatter(*starts.T, c="red", s=8, depthshade=False)
            ax.scatter(*goals.T, c="green", s=24, marker="*", depthshade=False)
            ax.view_init(elev=30.0, azim=azimuth)
            ax.set_xlim(lo[0], hi[0])
            ax.set_ylim(lo[1], hi[1])
            ax.set_zlim(lo[2], hi[2])
            ax.set_title(
                f"{key}, {'paper policy (r = 0)' if label == PLAIN else label}\n"
                f"collision {np.mean(e['collided']):.2f}, success {np.mean(e['success']):.2f}",
                fontsize=8,
            )
    fig.suptitle(
        f"{case.scene.name}: rollouts (red: enters the true solid; dashed: exact geometry); "
        f"cloud coloured by u (0 purple, 1 yellow) ({SYNTHETIC_NOTE})",
        fontsize=9,
    )
    save_figure(fig, out / f"{case.scene.name}_uncertainty.png")


def _summary_figure(out: Path, payload: dict) -> None:
    """Rows: collision, success, path length ratio, DFD; columns: modes; x: severity."""
    from matplotlib.figure import Figure

    from vger_jax.viz.scene_figures import SYNTHETIC_NOTE, save_figure

    agg = payload["aggregate"]
    labels = list(payload["policies"])
    modes = sorted({c.split("/")[0] for c in agg if not c.startswith("none")}) or ["none"]
    metrics = [
        ("collision_rate", "collision rate"),
        ("success_rate", "success rate"),
        ("path_length_ratio_mean", "path length / exact"),
        ("normalized_dfd_mean", "normalised DFD"),
    ]
    fig = Figure(figsize=(3.6 * len(modes), 2.6 * len(metrics)))
    for j, mode in enumerate(modes):
        keys = (["none/none"] if "none/none" in agg else []) + [c for c in agg if c.startswith(f"{mode}/")]
        xs = [payload["results"][next(iter(payload["results"]))]["conditions"][k]["severity_value"] for k in keys]
        for i, (metric, name) in enumerate(metrics):
            ax = fig.add_subplot(len(metrics), len(modes), i * len(modes) + j + 1)
            for label in labels:
                ax.plot(
                    xs,
                    [agg[k][label][metric] for k in keys],
                    marker="o" if not label.startswith("uniform") else "x",
                    ls="--" if label.startswith("uniform") else "-",
                    label="paper (r = 0)" if label == PLAIN else label,
                )
            ax.set_xticks(xs)
            ax.set_xticklabels([k.split("/")[1] for k in keys])
            ax.grid(alpha=0.3)
            if j == 0:
                ax.set_ylabel(name)
            if i == 0:
                ax.set_title(f"hallucination: {mode}")
            if i == 0 and j == len(modes) - 1:
                ax.legend(fontsize=7)
    fig.suptitle(
        f"Uncertainty-aware vs paper policy, mean over {len(payload['results'])} scenes "
        f"({payload['field']} field; {SYNTHETIC_NOTE}, synthetic hallucinations)",
        fontsize=9,
    )
    save_figure(fig, out / "uncertainty_summary.png")


if __name__ == "__main__":
    main()
