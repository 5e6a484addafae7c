"""Frame-count ablation (the paper's K = 3, 5, 7, 10, 15 on the table scene), synthetic.

    python experiments/ablation_frames.py --out results/ablation_frames          # full
    python experiments/ablation_frames.py --out /tmp/ablation --quick            # tests
    python experiments/ablation_frames.py --out results/ablation_paper --preset paper   # seeds 0 1 2, intervals

K frames are subsampled uniformly from the rendered video (frame 0, the input, always kept),
fused, and scored by ICP-aligned Chamfer in the ground truth's [-1, 1] frame, with exact
depth and with i.i.d. depth noise (default 5 mm) so that more frames also means more noisy
points. Writes ablation_frames.json, ablation_frames.md and PNG figures. SYNTHETIC.
``--seeds`` (``--preset paper``: 0 1 2) repeats it (ground-truth sample, depth noise and the
Chamfer subsample change with the seed) and reports mean [bootstrap 95 % interval] per K.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import vger_jax  # noqa: E402,F401  (sets XLA flags before jax starts)

# isort: split

from _common import SYNTHETIC_BANNER, Stopwatch, environment, git_commit, markdown_table, write_results  # noqa: E402
from _paper import PAPER_FRAMES, bootstrap_mean_ci, fmt_ci  # noqa: E402

PAPER_KS = (3, 5, 7, 10, 15)
PAPER_TABLE_CHAMFER = PAPER_FRAMES  # their real table scene


def main(argv=None) -> dict:
    from vger_jax.evaluation import scene_suite as bench
    from vger_jax.host import uniform_frame_indices
    from vger_jax.scenes import SCENE_NAMES

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="results folder")
    parser.add_argument("--quick", action="store_true", help="tiny images and clouds (the tests' setting)")
    parser.add_argument("--scene", default="table", choices=SCENE_NAMES)
    parser.add_argument("--ks", type=int, nargs="+", default=list(PAPER_KS))
    parser.add_argument(
        "--noise", type=float, nargs="+", default=[0.0, 0.005], help="fusion depth noise levels, metres"
    )
    parser.add_argument("--no-figures", action="store_true")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--preset", default="default", choices=["default", "paper"], help="paper: seeds 0 1 2 with intervals"
    )
    parser.add_argument("--seeds", type=int, nargs="+", default=None)
    args = parser.parse_args(argv)
    watch = Stopwatch()
    commit = git_commit()  # now, not at the end: others may commit while this runs

    seeds = args.seeds or ([0, 1, 2] if args.preset == "paper" else [args.seed])
    by_seed, floors = {}, {}
    clouds = {}
    for seed in seeds:
        settings = (bench.BenchmarkSettings.quick if args.quick else bench.BenchmarkSettings)(seed=seed)
        case = bench.prepare_case(args.scene, settings)
        floors[seed] = bench.sampling_floor(case, settings).to_dict()
        series: dict = {}
        for noise in args.noise:
            noisy = bench.BenchmarkSettings(**{**settings.to_dict(), "fusion_depth_noise": noise})
            rows = {}
            for k in args.ks:
                t = Stopwatch()
                recon = bench.reconstruct(case, "fusion", noisy, k_frames=k)
                s = bench.score(case, recon.points, settings).to_dict()
                s.update(
                    n_points=len(recon),
                    frames=uniform_frame_indices(len(case.video), k).tolist(),
                    source=recon.source,
                    wall_s=t(),
                )
                rows[str(k)] = s
                if noise == args.noise[0] and seed == seeds[0]:
                    clouds[k] = recon
            series[f"{noise:g}"] = rows
            print(
                f"seed {seed}, noise {noise:g} m: "
                + ", ".join(f"K={k} {rows[str(k)]['chamfer']:.4f}" for k in args.ks),
                flush=True,
            )
        by_seed[seed] = series
        if seed == seeds[0]:
            first_case = case
    case = first_case
    settings = (bench.BenchmarkSettings.quick if args.quick else bench.BenchmarkSettings)(seed=seeds[0])
    series, floor = by_seed[seeds[0]], floors[seeds[0]]
    aggregate = {
        n: {
            str(k): {
                m: bootstrap_mean_ci([[by_seed[sd][n][str(k)][m]] for sd in seeds])
                for m in ("chamfer", "accuracy", "completeness")
            }
            for k in args.ks
        }
        for n in series
    }
    aggregate_floor = bootstrap_mean_ci([[floors[sd]["chamfer"]] for sd in seeds])

    payload = {
        "experiment": "ablation_frames",
        "synthetic": True,
        "note": SYNTHETIC_BANNER,
        "commit": commit,
        "mode": "quick" if args.quick else "full",
        "scene": args.scene,
        "ks": args.ks,
        "settings": settings.to_dict(),
        "series_by_depth_noise_m": series,
        "sampling_floor": floor,
        "preset": args.preset,
        "seeds": seeds,
        "series_by_seed": {str(k): v for k, v in by_seed.items()},
        "sampling_floor_by_seed": {str(k): v for k, v in floors.items()},
        "aggregate": aggregate,
        "aggregate_sampling_floor": aggregate_floor,
        "interval": "percentile bootstrap 95 % over seeds (2000 resamples)",
        "paper_table_chamfer": PAPER_TABLE_CHAMFER,
        "environment": environment(),
        "wall_s": watch(),
    }
    write_results(args.out, "ablation_frames", payload, _markdown(payload))
    if not args.no_figures:
        _figures(args.out, case, clouds, payload)
    print(f"wrote {args.out}/ablation_frames.json and .md in {payload['wall_s']:.1f} s")
    return payload


def _markdown(payload: dict) -> str:
    if len(payload["seeds"]) > 1 or payload["preset"] == "paper":
        return _markdown_seeds(payload)
    ks = payload["ks"]
    s = payload["settings"]
    text = [
        f"# Frame-count ablation on the {payload['scene']} scene ({payload['mode']} mode)\n",
        f"{payload['note']}\n",
        f"Commit {payload['commit']}; {s['width']}x{s['height']} images, {s['n_frames']}-frame video, "
        f"{s['reference_points']} ground-truth points; ICP-aligned Chamfer in the [-1, 1] frame, "
        f"accuracy / completeness in brackets. Wall time {payload['wall_s']:.1f} s.\n",
    ]
    rows = []
    for noise, r in payload["series_by_depth_noise_m"].items():
        rows.append(
            [f"fusion, depth noise {noise} m"]
            + [
                f"{r[str(k)]['chamfer']:.4f} ({r[str(k)]['accuracy']:.4f} / {r[str(k)]['completeness']:.4f})"
                for k in ks
            ]
        )
    rows.append(["sampling floor"] + [f"{payload['sampling_floor']['chamfer']:.4f}"] * len(ks))
    paper = payload["paper_table_chamfer"]
    rows.append(
        ["paper (real table scene, DUSt3R on Seva frames)"] + [f"{paper[k]:.3f}" if k in paper else "" for k in ks]
    )
    text.append(markdown_table(["K"] + [str(k) for k in ks], rows))
    return "\n".join(text)


def _markdown_seeds(payload: dict) -> str:
    ks = payload["ks"]
    s = payload["settings"]
    text = [
        f"# Frame-count ablation on the {payload['scene']} scene ({payload['mode']} mode, seeds {payload['seeds']})\n",
        f"{payload['note']}\n",
        f"Commit {payload['commit']}; {s['width']}x{s['height']} images, {s['n_frames']}-frame video, "
        f"{s['reference_points']} ground-truth points; ICP-aligned Chamfer in the [-1, 1] frame, mean over seeds "
        f"[{payload['interval']}]. Wall time {payload['wall_s']:.1f} s.\n",
    ]
    rows = [
        [f"fusion, depth noise {noise} m"] + [fmt_ci(r[str(k)]["chamfer"], 4) for k in ks]
        for noise, r in payload["aggregate"].items()
    ]
    rows.append(["sampling floor"] + [fmt_ci(payload["aggregate_sampling_floor"], 4)] * len(ks))
    paper = payload["paper_table_chamfer"]
    rows.append(
        ["paper (real table scene, DUSt3R on Seva frames)"] + [f"{paper[k]:.3f}" if k in paper else "" for k in ks]
    )
    text.append(markdown_table(["K"] + [str(k) for k in ks], rows))
    return "\n".join(text)


def _figures(out: Path, case, clouds: dict, payload: dict) -> None:
    from vger_jax.viz.scene_figures import ablation_figure, clouds_figure, save_figure, side_azimuth

    ks = payload["ks"]
    rows = {
        f"fusion, noise {n} m": [r[str(k)]["chamfer"] for k in ks]
        for n, r in payload["series_by_depth_noise_m"].items()
    }
    rows["sampling floor"] = [payload["sampling_floor"]["chamfer"]] * len(ks)
    save_figure(
        ablation_figure(ks, rows, f"{case.scene.name}: Chamfer vs frames fused", "Chamfer, [-1, 1] frame"),
        out / "ablation_frames.png",
    )
    panels = {f"K = {k}": (clouds[k].points, clouds[k].colors) for k in ks}
    save_figure(
        clouds_figure(
            panels,
            (case.scene.bounds_min, case.scene.bounds_max),
            f"{case.scene.name}: fused clouds by frame count",
            azimuth=side_azimuth(case.video.cameras.forward[0]),
        ),
        out / "ablation_frames_clouds.png",
    )


if __name__ == "__main__":
    main()
