"""``report.md`` of a pipeline run: tables of every stage's numbers and the figures.

Figures made here go into ``RUN_DIR/figures/`` (input view, frames with the K selected ones
marked, the fused cloud beside the single-view baseline); the stages' own figures (``udf/fit.png``,
``rollout/rollout.png``, ``rollout/vector_field.png``, ``arm/arm.png``) are linked where they are.
A synthetic run says so at the top and in every figure title.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from vger_jax.layout import FIGURES_DIR, REPORT_FILE, RunFolder  # noqa: F401  (REPORT_FILE: re-exported)
from vger_jax.storage import atomic_write_text, read_png

FIGURES = FIGURES_DIR


def _json(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.is_file() else None


def _fmt(value, digits: int = 4) -> str:
    if value is None:
        return "–"
    if isinstance(value, float):
        return f"{value:.{digits}g}"
    return str(value)


def _table(rows: list[tuple], header: tuple) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(_fmt(v) for v in row) + " |" for row in rows]
    return lines + [""]


def uncertainty_figure(points: np.ndarray, u: np.ndarray, note: str, max_points: int = 12_000):
    """The filtered cloud coloured by per-point uncertainty u in [0, 1], and its histogram."""
    from matplotlib.figure import Figure

    rng = np.random.default_rng(0)
    if len(points) > max_points:
        pick = rng.choice(len(points), max_points, replace=False)
        points, u = points[pick], u[pick]
    fig = Figure(figsize=(9.0, 4.2))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    sc = ax.scatter(*points.T, c=u, s=0.5, cmap="viridis", vmin=0.0, vmax=1.0, depthshade=False, linewidths=0)  # pyright: ignore[reportArgumentType]  (a 3-D axes; the stubs type it as 2-D)
    fig.colorbar(sc, ax=ax, shrink=0.7, label="u")
    ax.set_title("cloud coloured by uncertainty u", fontsize=9)
    ax.tick_params(labelsize=6)
    hist = fig.add_subplot(1, 2, 2)
    hist.hist(u, bins=40, range=(0.0, 1.0), color="tab:blue")
    hist.set_xlabel("u (0: confident and near the input view)")
    hist.set_ylabel("points")
    fig.suptitle(f"Per-point uncertainty ({note})", fontsize=10)
    return fig


def _figures(root: Path, manifest: dict) -> dict[str, str]:
    """Makes the run-level figures; returns name -> path relative to ``root``."""
    from vger_jax.cloud import load_cloud
    from vger_jax.viz.scene_figures import clouds_figure, frames_figure, input_view_figure, save_figure

    synthetic = manifest["synthetic"]
    note = "synthetic scene" if synthetic else "real image"
    out: dict[str, str] = {}
    run = RunFolder(root)
    figures = run.figures

    def relative(path: Path) -> str:
        return path.relative_to(root).as_posix()

    if run.input.image.is_file():
        image = read_png(run.input.image)
        save_figure(input_view_figure(image, "Input image", note=note), figures.input)
        out["input"] = relative(figures.input)
    video = _json(run.video.info)
    selected = _json(run.reconstruction.selected)
    if video is not None:
        names = video["frames"]
        show = np.unique(np.linspace(0, len(names) - 1, min(len(names), 10)).round().astype(int))
        if selected is not None:  # always show the frames the reconstructor saw
            show = np.unique(np.concatenate([show, selected["indices"]]))[:15]
        frames = np.stack([read_png(run.video.frame(names[i])) for i in show])
        label = f"{'rendered' if video['synthetic'] else 'generated'} frames ({video['source']}); * = given to the reconstructor"
        save_figure(
            frames_figure(frames, show, "Video", note=label, highlight=() if selected is None else selected["indices"]),
            figures.frames,
        )
        out["frames"] = relative(figures.frames)
    clouds = {}
    if run.cloud.cloud.is_file():
        c = load_cloud(run.cloud.cloud)
        clouds["fused (filtered)"] = (c.points, c.colors)
    if run.single_view.cloud.is_file():
        c = load_cloud(run.single_view.cloud)
        clouds["single view"] = (c.points, c.colors)
    if run.cloud.point_uncertainty.is_file():
        from vger_jax.uncertainty import load_point_uncertainty

        points, u, _ = load_point_uncertainty(run.cloud.root)
        save_figure(uncertainty_figure(points, u, note), figures.uncertainty)
        out["uncertainty"] = relative(figures.uncertainty)
    if clouds:
        every = np.concatenate([p for p, _ in clouds.values()])
        lo, hi = np.percentile(every, 0.5, axis=0), np.percentile(every, 99.5, axis=0)
        title, azimuth = "Point clouds", -60.0
        if run.video.cameras.is_file():
            # Seen from opposite the input camera: what a single view cannot see shows there.
            with np.load(run.video.cameras) as z:
                away = 0.5 * (lo + hi) - z["c2w"][0][:3, 3]
            azimuth = float(np.degrees(np.arctan2(away[1], away[0])))
            title = "Point clouds, seen from opposite the input view"
        save_figure(clouds_figure(clouds, (lo, hi), title, note=note, azimuth=azimuth), figures.clouds)
        out["clouds"] = relative(figures.clouds)
    return out


def write_report(root: str | Path, manifest: dict) -> Path:
    """Writes ``root/report.md`` (and ``root/figures/``) from what the run folder holds."""
    root = Path(root)
    run = RunFolder(root)
    figs = _figures(root, manifest)
    lines = _header(manifest)
    for section in (
        _input_section,
        _cloud_sections,
        _udf_section,
        _rollout_section,
        _policy_comparison_section,
        _arm_section,
        _motion_section,
    ):
        lines += section(run, manifest["settings"], figs)
    lines += ["## Settings", "", "```json", json.dumps(manifest["settings"], indent=2), "```", ""]
    atomic_write_text(run.report, "\n".join(lines))
    return run.report


def _header(manifest: dict) -> list[str]:
    s = manifest["settings"]
    lines = ["# VGER run report", ""]
    if manifest["synthetic"]:
        lines += [f"> **Synthetic run.** {manifest['synthetic_note']}.", ""]
    lines += [
        f"- input: {manifest.get('image') or 'rendered input view of scene ' + str(s['scene'])}",
        f"- backends: video `{s['video']}`, fusion `{s['fusion']}`, single view `{s['single_view']}`",
        f"- device: {manifest['device']}; vger_jax {manifest['versions'].get('vger_jax', '?')}, "
        f"jax {manifest['versions'].get('jax', '?')}; updated {manifest.get('updated') or manifest['created']}",
        "",
    ]
    stage_rows = [(name, st["status"], round(st["seconds"], 1)) for name, st in manifest["stages"].items()]
    return lines + ["## Stages", ""] + _table(stage_rows, ("stage", "status", "seconds"))


def _input_section(run: RunFolder, s: dict, figs: dict) -> list[str]:
    lines: list[str] = []
    info = _json(run.input.info)
    if info is not None:
        lines += ["## Input", "", f"Source: {info['source']}; {info['shape'][1]}×{info['shape'][0]} pixels."]
        lines += [f"- note: {n}" for n in info.get("notes", [])] + [""]
        if "input" in figs:
            lines += [f"![input view]({figs['input']})", ""]
    video = _json(run.video.info)
    if video is not None:
        lines += [
            "## Video",
            "",
            f"{len(video['frames'])} frames of {video['size'][0]}×{video['size'][1]} from "
            f"{video['source']} (camera path `{s['camera_preset'] or 'default'}`); K = {s['k_frames']} given "
            "to the reconstructor (frame 0, the input view, always).",
            "",
        ]
        if "frames" in figs:
            lines += [f"![frames]({figs['frames']})", ""]
    return lines


def _cloud_sections(run: RunFolder, s: dict, figs: dict) -> list[str]:
    lines: list[str] = []
    recon = _json(run.reconstruction.info)
    cloud = _json(run.cloud.info)
    single = _json(run.single_view.single_view_info)
    if recon is not None:
        rows = [("fused", recon["source"], recon["n_points"], cloud["n_points_kept"] if cloud else None)]
        if single is not None:
            rows.append(("single view", single["source"], single["n_points"], single["n_points"]))
        lines += ["## Point clouds", ""] + _table(rows, ("cloud", "from", "points", "kept after filter"))
        if cloud is not None:
            rule = (
                f"threshold {cloud['threshold']}"
                if cloud["threshold"] is not None
                else f"percentile {cloud['percentile']}"
                if cloud["percentile"] is not None
                else "the kind's default"
            )
            lines += [f"Confidence filter: {rule} (kind `{cloud['confidence_kind']}`).", ""]
        if "clouds" in figs:
            lines += [f"![clouds]({figs['clouds']})", ""]
    if cloud is not None and "uncertainty" in cloud:
        un = cloud["uncertainty"]
        radius = s.get("rollout", {}).get("uncertainty_radius", s.get("uncertainty_radius", 0.0))
        lines += [
            "## Uncertainty (beyond the paper)",
            "",
            f"Per-point uncertainty u from the model's confidence and the distance of each point's frame "
            f"from the input view (`vger_jax.uncertainty`): mean {un['mean']:.3f}, p90 {un['p90']:.3f}, "
            f"max {un['max']:.3f}. "
            + (
                f"The policy avoided f − r·u(x) with r = {radius:g} (normalised units)."
                if radius
                else "The policy used f itself (r = 0, the paper's policy); `--rollout.uncertainty-radius` turns the "
                "inflation on."
            ),
            "",
        ]
        if "uncertainty" in figs:
            lines += [f"![uncertainty]({figs['uncertainty']})", ""]
    return lines


def _link(run: RunFolder, path: Path) -> str:
    return path.relative_to(run.root).as_posix()


def _udf_section(run: RunFolder, s: dict, figs: dict) -> list[str]:
    lines: list[str] = []
    fit = _json(run.udf.metrics)
    if fit is not None:
        acc = fit["accuracy"]
        td, box = acc["training_distribution"]["all"], acc.get("uniform_box", {}).get("all", {})
        lines += [
            "## Unsigned distance field",
            "",
            f"SIREN, preset `{fit['preset']}`, {fit['steps']} steps, {fit['report']['n_points']} points, "
            f"{fit['wall_s']:.1f} s. Held-out |f − d| in normalised units (d by an exact KD-tree):",
            "",
        ]
        lines += _table(
            [
                ("training distribution", td.get("mean"), td.get("median"), td.get("p90")),
                ("uniform in the box", box.get("mean"), box.get("median"), box.get("p90")),
            ],
            ("queries", "mean", "median", "p90"),
        )
        lines += _safety_table(fit["report"].get("safety"))
        lines += [f"![UDF slices and loss]({_link(run, run.udf.figure)})", ""]
    return lines


def _safety_table(safety: dict | None) -> list[str]:
    """The fit's false/missed-obstacle numbers (``udf.safety``), one small table."""
    if not safety:
        return []
    th = safety["thresholds"]
    against = (
        f"the full cloud ({safety['n_reference_points']} points)"
        if safety["truth"] == "cloud"
        else "the exact geometry"
    )
    rows = [
        (
            f"false obstacles (d ≥ {th['false_min_distance']} reads f < {th['false_ratio']}·d)",
            f"{100 * safety['false_obstacle_rate']:.2f} % of {safety['n_false_candidates']}",
        ),
        (
            f"phantoms (d ≥ {th['phantom_min_distance']} reads f < {th['phantom_max_value']})",
            f"{safety['n_phantom']} of {safety['n_phantom_candidates']}",
        ),
        (
            f"missed obstacles (d ≤ {th['missed_max_distance']} reads f > d + {th['missed_margin']})",
            f"{100 * safety['missed_obstacle_rate']:.2f} % of {safety['n_missed_candidates']}",
        ),
        ("worst under-read / over-read", f"{safety['worst_under_read']:.3f} / {safety['worst_over_read']:.3f}"),
    ]
    verdict = "meets" if safety["meets_targets"] else "**misses**"
    return [
        "",
        f"Field safety against {against}, normalised units; the field {verdict} the targets "
        "(≤ 0.1 % false, no phantom, ≤ 0.1 % missed). Marked on the slices below.",
        "",
    ] + _table(rows, ("check", "rate"))


def _rollout_section(run: RunFolder, s: dict, figs: dict) -> list[str]:
    lines: list[str] = []
    roll = _json(run.rollout.metrics)
    summary = _json(run.rollout.summary)
    if roll is not None:
        sm = summary or roll["summary"]
        rows = [
            ("reached goal", sm["reached_fraction"]),
            ("collided (UDF < robot radius)", sm["collision_fraction"]),
            ("min UDF value", sm["min_distance"]),
            ("mean path / straight line", sm["mean_path_ratio"]),
            ("mean time to goal (s)", sm["mean_time_to_goal"]),
        ]
        if "true_collision_fraction" in sm:
            rows += [
                ("collided with the true geometry", sm["true_collision_fraction"]),
                ("min clearance to the true geometry (m)", sm["true_min_clearance"]),
            ]
        lines += [
            "## Policy rollouts",
            "",
            f"{roll['num_starts']} starts to goal {np.round(roll['goal'], 3).tolist()}, {roll['steps']} "
            f"{roll['integrator']} steps of {roll['dt']:g}.",
            "",
        ] + _table(rows, ("metric", "value"))
        lines += [
            f"![trajectories]({_link(run, run.rollout.figure)})",
            "",
            f"![vector field]({_link(run, run.rollout.vector_field_figure)})",
            "",
        ]
    return lines


def _policy_row(name: str, sm: dict) -> tuple:
    return (
        name,
        sm["reached_fraction"],
        sm["collision_fraction"],
        sm.get("true_collision_fraction"),
        sm.get("closest_cloud_approach"),
        sm["mean_path_ratio"],
    )


def _policy_comparison_section(run: RunFolder, s: dict, figs: dict) -> list[str]:
    """The run's policy and the other one (``rollout.compare_policies``) on the same starts."""
    main, other = _json(run.rollout.summary), _json(run.rollout.compare.summary)
    if main is None or other is None or "policy" not in main:
        return []
    rows = [_policy_row(sm["policy"]["name"], sm) for sm in (main, other)]
    lines = [
        "## The paper's policy and the guided one",
        "",
        "The same starts and goal under both base DS: the paper's straight-line attractor and the geodesic "
        "guidance (around obstacles, beyond the paper).",
        "",
    ]
    lines += _table(
        rows,
        (
            "policy",
            "reached",
            "collided (UDF)",
            "collided (true geometry)",
            "closest approach to the cloud",
            "path / straight line",
        ),
    )
    lines += [
        f"| ![{main['policy']['name']}]({_link(run, run.rollout.figure)}) "
        f"| ![{other['policy']['name']}]({_link(run, run.rollout.compare.figure)}) |",
        "|---|---|",
        "",
    ]
    return lines


def _arm_section(run: RunFolder, s: dict, figs: dict) -> list[str]:
    lines: list[str] = []
    arm = _json(run.arm.metrics)
    if arm is not None:
        rows = []
        for mode, m in arm["modes"].items():
            sm = m["summary"]
            rows.append(
                (
                    mode,
                    sm["reached_fraction"],
                    sm["collision_fraction"],
                    sm["min_clearance"],
                    sm["mean_final_ee_error"],
                    sm["position_limit_violations"] + sm["velocity_limit_violations"],
                )
            )
        lines += [
            "## Arm",
            "",
            f"{arm['model']} at base {np.round(arm['base_position'], 3).tolist()} "
            f"(yaw {arm['base_yaw']:.2f} rad), {arm['steps']} steps of {arm['dt']:g} s, {arm['integration']}.",
            "",
        ]
        lines += _table(
            rows, ("avoidance", "reached", "colliding", "min clearance (m)", "final EE error (m)", "limit violations")
        )
        lines += [f"- warning: {w}" for w in arm["warnings"]]
        lines += ["", f"![arm]({_link(run, run.arm.figure)})", ""]
    return lines


def _motion_section(run: RunFolder, s: dict, figs: dict) -> list[str]:
    """Links to the motion and export files the run folder holds (``vger_jax.pipeline.motion``);
    the GIFs embedded as images."""
    offline = s.get("video") == "rendered" or s.get("fusion") in ("depth-fusion", "single-view-depth")
    synthetic = "synthetic " if offline else ""
    gifs = [
        (run.video.gif, f"the {synthetic}video"),
        (run.rollout.animation, f"{synthetic}rollouts over time"),
        (run.arm.animation, f"the {synthetic}arm moving, link spheres coloured by clearance (UDF − radius)"),
    ]
    files = [
        (run.video.mp4, "the generated frames as MP4"),
        (run.video.transforms, "the frames' cameras for nerfstudio (`ns-train ... --data video/`)"),
        (run.udf.mesh, "the UDF's iso-surface (MeshLab, Blender, trimesh; `vger export mesh` for other levels)"),
        (run.scene_html, "the whole run as a viser scene: open in any browser, no server"),
        (run.scene, "the same as a viser recording (see `vger_jax.exports.scene`)"),
    ]
    present = [(p, t) for p, t in gifs + files if p.is_file()]
    if not present:
        return []
    lines = ["## Motion and exports", ""]
    if synthetic:
        lines += ["Everything here is synthetic (offline backends on a known scene).", ""]
    lines += [f"- [{_link(run, p)}]({_link(run, p)}): {t}" for p, t in present] + [""]
    lines += [f"![{t}]({_link(run, p)})" + "\n" for p, t in gifs if p.is_file()]
    return lines
