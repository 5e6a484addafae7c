"""Reconstruction table (the paper's Chamfer table, on the synthetic scenes).

    python experiments/reconstruction_table.py --out results/reconstruction          # full
    python experiments/reconstruction_table.py --out /tmp/recon --quick              # tests
    python experiments/reconstruction_table.py --out results/recon_paper --preset paper   # 3 seeds, paper's rows beside

For each scene: the single-view baseline with smeared depth, single-view exact depth, and
multi-view fusion of K = 10 frames of the rendered video, each scored against the ground
truth by ICP-aligned Chamfer distance in the ground truth's [-1, 1] frame (accuracy and
completeness reported too), plus the sampling floor (a second sample of the true surface).
A sweep over the baseline's smearing strength shows how much of its error that knob sets.
Writes reconstruction.json, reconstruction.md and PNG figures into --out. SYNTHETIC.

``--preset paper`` adds the single-view VGGT and DUSt3R rows as labelled synthetic stand-ins
(``make_paper_clouds.STAND_INS``), runs seeds 0, 1, 2 (``--seeds``: the ground-truth sample,
the ICP/Chamfer subsample and the stand-ins' noise change with the seed) and reports the mean
with a bootstrap 95 % interval over seeds, the paper's Table 1 beside each row.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import vger_jax  # noqa: E402,F401  (sets XLA flags before jax starts)

# isort: split

from _common import SYNTHETIC_BANNER, Stopwatch, environment, git_commit, markdown_table, write_results  # noqa: E402
from _paper import PAPER_CHAMFER, PAPER_ROW_OF, bootstrap_mean_ci, fmt_ci, paper_cell  # noqa: E402

PAPER_SCENES = ("garden", "bench", "table", "office", "stone", "cabinet")  # the paper's column order


def main(argv=None) -> dict:
    from vger_jax.evaluation import scene_suite as bench
    from vger_jax.scenes import SCENE_NAMES

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="results folder")
    parser.add_argument("--quick", action="store_true", help="tiny images and clouds (the tests' setting)")
    parser.add_argument("--scenes", nargs="+", default=list(SCENE_NAMES), choices=SCENE_NAMES)
    parser.add_argument(
        "--blur-sweep",
        type=float,
        nargs="*",
        default=None,
        help="extra smearing strengths for the baseline (default: 0.005 0.02; none in --quick)",
    )
    parser.add_argument("--no-figures", action="store_true")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--preset",
        default="default",
        choices=["default", "paper"],
        help="paper: + VGGT/DUSt3R single-view stand-ins, seeds 0 1 2, intervals, the paper's numbers",
    )
    parser.add_argument(
        "--seeds", type=int, nargs="+", default=None, help="seeds to run (default: --seed; paper: 0 1 2)"
    )
    args = parser.parse_args(argv)
    watch = Stopwatch()
    commit = git_commit()  # now, not at the end: others may commit while this runs

    from make_paper_clouds import PAPER_STRUCTURES, STAND_INS, reconstruct_structure

    seeds = args.seeds or ([0, 1, 2] if args.preset == "paper" else [args.seed])
    methods = list(bench.METHODS) + (list(STAND_INS) if args.preset == "paper" else [])
    labels = {**bench.METHODS, **{m: PAPER_STRUCTURES[m] for m in STAND_INS}}
    by_seed: dict = {}
    for seed in seeds:
        settings = (bench.BenchmarkSettings.quick if args.quick else bench.BenchmarkSettings)(seed=seed)
        default_sweep = [] if (args.quick or args.preset == "paper") else [0.005, 0.02]
        sweep = args.blur_sweep if args.blur_sweep is not None else default_sweep
        results: dict = {}
        for name in args.scenes:
            scene_watch = Stopwatch()
            case = bench.prepare_case(name, settings)
            row: dict = {"sampling_floor": bench.sampling_floor(case, settings).to_dict()}
            clouds = {}
            for method in methods:
                t = Stopwatch()
                if method in bench.METHODS:
                    recon = bench.reconstruct(case, method, settings)
                    points, source, synthetic, n = recon.points, recon.source, recon.synthetic, len(recon)
                    clouds[method] = recon
                else:
                    points = reconstruct_structure(case, method, settings)
                    source, synthetic, n = f"SingleViewDepth stand-in {STAND_INS[method]}", True, len(points)
                s_ = bench.score(case, points, settings).to_dict()
                s_.update(n_points=n, source=source, synthetic=synthetic, wall_s=t())
                row[method] = s_
            for sigma in sweep:
                swept = bench.BenchmarkSettings(**{**settings.to_dict(), "blur_sigma": sigma})
                recon = bench.reconstruct(case, "single_smeared", swept)
                s_ = bench.score(case, recon.points, settings).to_dict()
                s_.update(n_points=len(recon), source=recon.source, synthetic=True)
                row[f"single_smeared@{sigma:g}"] = s_
            row["wall_s"] = scene_watch()
            results[name] = row
            if not args.no_figures and seed == seeds[0]:
                _figures(args.out, case, clouds, settings)
            print(
                f"seed {seed} {name}: "
                + ", ".join(f"{m} {row[m]['chamfer']:.4f}" for m in methods)
                + f" ({row['wall_s']:.1f} s)",
                flush=True,
            )
        by_seed[seed] = results
    results = by_seed[seeds[0]]
    settings = (bench.BenchmarkSettings.quick if args.quick else bench.BenchmarkSettings)(seed=seeds[0])
    aggregate = {
        name: {
            m: {
                k: bootstrap_mean_ci([[by_seed[sd][name][m][k]] for sd in seeds])
                for k in ("chamfer", "accuracy", "completeness")
            }
            for m in [*methods, "sampling_floor"] + [k for k in results[name] if k.startswith("single_smeared@")]
        }
        for name in args.scenes
    }

    payload = {
        "experiment": "reconstruction_table",
        "synthetic": True,
        "note": SYNTHETIC_BANNER,
        "commit": commit,
        "mode": "quick" if args.quick else "full",
        "settings": settings.to_dict(),
        "blur_sweep": sweep,
        "methods": {m: labels[m] for m in methods},
        "preset": args.preset,
        "seeds": seeds,
        "results": results,
        "results_by_seed": {str(k): v for k, v in by_seed.items()},
        "aggregate": aggregate,
        "interval": "percentile bootstrap 95 % over seeds (2000 resamples); with 3 seeds it spans about their range",
        "paper_chamfer": PAPER_CHAMFER,
        "paper_row_of": PAPER_ROW_OF,
        "environment": environment(),
        "wall_s": watch(),
    }
    write_results(args.out, "reconstruction", payload, _markdown(payload))
    print(f"wrote {args.out}/reconstruction.json and .md in {payload['wall_s']:.1f} s")
    return payload


def _markdown(payload: dict) -> str:
    if len(payload["seeds"]) > 1 or payload["preset"] == "paper":
        return _markdown_seeds(payload)
    results, methods = payload["results"], list(payload["methods"])
    scenes = list(results)
    s = payload["settings"]
    text = [
        f"# Reconstruction: ICP-aligned Chamfer distance, [-1, 1] frame ({payload['mode']} mode)\n",
        f"{payload['note']}\n",
        f"Commit {payload['commit']}; {s['width']}x{s['height']} images, {s['n_frames']}-frame video, "
        f"K = {s['k_frames']} fused, baseline smearing sigma = {s['blur_sigma']} x width, "
        f"{s['reference_points']} ground-truth points, clouds subsampled to {s['max_points']}; "
        f"wall time {payload['wall_s']:.1f} s.\n",
        "## Chamfer (lower is better)\n",
    ]
    rows = [[payload["methods"][m]] + [results[n][m]["chamfer"] for n in scenes] for m in methods]
    rows += [
        [f"baseline, sigma = {sig:g} x width"] + [results[n][f"single_smeared@{sig:g}"]["chamfer"] for n in scenes]
        for sig in payload["blur_sweep"]
    ]
    rows.append(
        ["sampling floor (2nd sample of the true surface)"] + [results[n]["sampling_floor"]["chamfer"] for n in scenes]
    )
    text.append(markdown_table(["method"] + scenes, rows))
    text.append("\n## Accuracy / completeness (estimate -> truth / truth -> estimate)\n")
    rows = [
        [payload["methods"][m]]
        + [f"{results[n][m]['accuracy']:.4f} / {results[n][m]['completeness']:.4f}" for n in scenes]
        for m in methods
    ]
    text.append(markdown_table(["method"] + scenes, rows))
    return "\n".join(text)


def _markdown_seeds(payload: dict) -> str:
    """Mean [bootstrap 95 % interval] over seeds, the paper's row under each of ours."""
    agg, methods = payload["aggregate"], list(payload["methods"])
    scenes = [n for n in PAPER_SCENES if n in agg] + [n for n in agg if n not in PAPER_SCENES]
    s = payload["settings"]
    text = [
        f"# Reconstruction: ICP-aligned Chamfer distance, [-1, 1] frame ({payload['mode']} mode, preset {payload['preset']})\n",
        f"{payload['note']} The VGGT / DUSt3R single-view rows are synthetic stand-ins (our single-view error "
        "model with other parameters), not those models.\n",
        f"Commit {payload['commit']}; seeds {payload['seeds']}; {s['width']}x{s['height']} images, {s['n_frames']}-frame video, "
        f"K = {s['k_frames']} fused, {s['reference_points']} ground-truth points, clouds subsampled to {s['max_points']}; "
        f"wall time {payload['wall_s']:.1f} s. Cells: mean over seeds [{payload['interval']}]. "
        "Paper rows: their real scenes (not comparable in value; compare orderings).\n",
        "## Chamfer (lower is better)\n",
    ]
    rows = []
    for m in methods:
        rows.append([payload["methods"][m]] + [fmt_ci(agg[n][m]["chamfer"], 4) for n in scenes])
        if m in PAPER_ROW_OF:
            rows.append([f"paper: {PAPER_ROW_OF[m]}"] + [paper_cell(PAPER_CHAMFER, PAPER_ROW_OF[m], n) for n in scenes])
    rows.append(
        ["sampling floor (2nd sample of the true surface)"]
        + [fmt_ci(agg[n]["sampling_floor"]["chamfer"], 4) for n in scenes]
    )
    text.append(markdown_table(["method"] + scenes, rows))
    text.append("\n## Accuracy / completeness (estimate -> truth / truth -> estimate), mean over seeds\n")
    rows = [
        [payload["methods"][m]]
        + [f"{agg[n][m]['accuracy']['mean']:.4f} / {agg[n][m]['completeness']['mean']:.4f}" for n in scenes]
        for m in methods
    ]
    text.append(markdown_table(["method"] + scenes, rows))
    return "\n".join(text)


def _figures(out: Path, case, clouds: dict, settings) -> None:
    from vger_jax.host import uniform_frame_indices
    from vger_jax.viz.scene_figures import clouds_figure, frames_figure, input_view_figure, save_figure, side_azimuth

    name = case.scene.name
    save_figure(input_view_figure(case.image, name), out / f"{name}_input.png")
    idx = uniform_frame_indices(len(case.video), settings.k_frames)
    save_figure(
        frames_figure(
            case.video.frames[idx], case.video.frame_numbers[idx], f"{name}: the K = {settings.k_frames} fused frames"
        ),
        out / f"{name}_frames.png",
    )
    forward = case.video.cameras.forward[0]
    panels = {
        "single view, smeared depth": (clouds["single_smeared"].points, clouds["single_smeared"].colors),
        "single view, exact depth": (clouds["single_exact"].points, clouds["single_exact"].colors),
        f"fusion, K = {settings.k_frames}": (clouds["fusion"].points, clouds["fusion"].colors),
        "ground truth": (case.reference, None),
    }
    bounds = (case.scene.bounds_min, case.scene.bounds_max)
    save_figure(
        clouds_figure(
            panels, bounds, f"{name}: clouds seen from the side of the input view", azimuth=side_azimuth(forward)
        ),
        out / f"{name}_clouds.png",
    )


if __name__ == "__main__":
    main()
