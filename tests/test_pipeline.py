"""The single-image-to-policy pipeline with the offline (synthetic) backends: layout, manifest,
stage caching, settings changes, resume after an interrupted stage, and bad input."""

from __future__ import annotations

import json
import re
import warnings

import numpy as np
import pytest
from PIL import Image

from vger_jax.pipeline import PipelineError, RunSettings, load_image, resize_image, run_pipeline

SCENE = "table"


def _settings(
    *,
    arm: bool = False,
    rollout_steps: int | None = None,
    uncertainty_radius: float | None = None,
    udf_steps: int | None = None,
    n_starts: int | None = None,
    **overrides,
) -> RunSettings:
    base = RunSettings.smoke(scene=SCENE)
    rollout = base.rollout
    if rollout_steps is not None:
        rollout = rollout.replace(steps=rollout_steps)
    if uncertainty_radius is not None:
        rollout = rollout.replace(uncertainty_radius=uncertainty_radius)
    if n_starts is not None:
        rollout = rollout.replace(n_starts=n_starts)
    udf = base.udf if udf_steps is None else base.udf.replace(steps=udf_steps)
    return base.replace(run_arm=arm, rollout=rollout, udf=udf, **overrides)


class _Log(list):
    def __call__(self, line: str) -> None:
        self.append(line)

    def status(self, stage: str) -> str:
        for line in self:
            if f"] {stage}:" in line:
                return line.split(f"] {stage}: ", 1)[1].split(" ")[0]
        raise AssertionError(f"no log line for {stage}: {list(self)}")


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "run"
    log = _Log()
    manifest = run_pipeline(None, out, _settings(arm=True), progress=False, log=log)
    return out, manifest, log


def test_every_stage_writes_its_output(finished_run):
    out, manifest, log = finished_run
    assert all(
        log.status(s) == "running" for s in ("input", "video", "reconstruction", "cloud", "udf", "rollout", "arm")
    )
    frames = sorted((out / "video" / "frames").glob("*.png"))
    assert len(frames) == 6 and np.asarray(Image.open(frames[0])).shape == (64, 64, 3)
    assert json.loads((out / "reconstruction" / "selected.json").read_text())["indices"] == [0, 3, 5]
    from vger_jax.cloud import load_cloud

    cloud = load_cloud(out / "cloud" / "cloud.ply")
    assert cloud.confidence is not None and cloud.colors is not None
    assert len(cloud) == manifest["stages"]["cloud"]["n_points_kept"] < manifest["stages"]["cloud"]["n_points_raw"]
    for path in (
        "single_view/cloud.ply",
        "udf/udf.json",
        "udf/fit.png",
        "rollout/trajectories.npz",
        "rollout/summary.json",
        "arm/arm_trajectories.npz",
        "report.md",
        "figures/input.png",
        "figures/frames.png",
        "figures/clouds.png",
    ):
        assert (out / path).is_file(), path


def test_manifest_records_settings_versions_backends_and_synthetic(finished_run):
    out, manifest, _ = finished_run
    on_disk = json.loads((out / "manifest.json").read_text())
    assert on_disk["synthetic"] is True and "synthetic" in on_disk["synthetic_note"]
    assert on_disk["backends"] == {"video": "rendered", "fusion": "depth-fusion", "single_view": "single-view-depth"}
    assert on_disk["settings"]["scene"] == SCENE and on_disk["settings"]["k_frames"] == 3
    assert {"jax", "numpy", "vger_jax"} <= set(on_disk["versions"])
    keys = [st["key"] for name, st in on_disk["stages"].items() if st["status"] != "skipped"]
    assert len(set(keys)) == len(keys) and all(len(k) == 64 for k in keys)
    assert "synthetic" in on_disk["stages"]["video"]["source"]
    # which policy ran, with the guidance's r and build times; the closest approach to the full cloud
    policy = on_disk["stages"]["rollout"]["policy"]
    assert policy["guidance"] == "geodesic" and policy["frame"] == "field" and policy["r_world"] > 0
    assert policy["grid_build_s"] >= 0 and policy["map_build_s"] >= 0
    assert on_disk["settings"]["rollout"]["guidance"] == "geodesic"
    assert on_disk["stages"]["rollout"]["closest_cloud_approach"] >= 0


def test_report_is_labelled_synthetic_and_links_existing_figures(finished_run):
    out, _, _ = finished_run
    report = (out / "report.md").read_text()
    assert "**Synthetic run.**" in report
    for section in (
        "## Video",
        "## Point clouds",
        "## Uncertainty",
        "## Unsigned distance field",
        "## Policy rollouts",
        "## Arm",
    ):
        assert section in report
    import re

    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", report)
    assert len(links) >= 7 and all((out / link).is_file() for link in links), links


def test_rerun_reuses_every_stage(finished_run):
    out, manifest, _ = finished_run
    before = {p: p.stat().st_mtime_ns for p in (out / "udf").glob("*") if p.is_file()}
    log = _Log()
    again = run_pipeline(None, out, _settings(arm=True), progress=False, log=log)
    assert all(
        log.status(s) == "cached" for s in ("input", "video", "reconstruction", "cloud", "udf", "rollout", "arm")
    )
    assert {p: p.stat().st_mtime_ns for p in before} == before
    assert {k: v["key"] for k, v in again["stages"].items()} == {k: v["key"] for k, v in manifest["stages"].items()}


def test_changed_setting_reruns_only_its_stage_and_keeps_the_old_output(finished_run, tmp_path):
    import shutil

    out = tmp_path / "copy"
    shutil.copytree(finished_run[0], out)
    log = _Log()
    run_pipeline(None, out, _settings(arm=True, rollout_steps=120), progress=False, log=log)
    assert log.status("udf") == "cached" and log.status("arm") == "cached" and log.status("rollout") == "running"
    with np.load(out / "rollout" / "trajectories.npz") as z:
        assert z["trajectories"].shape[1] == 121
    previous = list((out / "previous").glob("rollout-*"))
    assert len(previous) == 1 and (previous[0] / "trajectories.npz").is_file()
    log = _Log()  # back to the first settings: restored, not recomputed
    run_pipeline(None, out, _settings(arm=True), progress=False, log=log)
    assert log.status("rollout") == "restored"
    with np.load(out / "rollout" / "trajectories.npz") as z:
        assert z["trajectories"].shape[1] == 151


def test_interrupted_udf_fit_resumes_to_the_same_field(finished_run, tmp_path, monkeypatch):
    """A crash inside the UDF stage: the re-run skips the finished stages, resumes the fit
    from its checkpoint, and ends with parameters identical to the uninterrupted run's."""
    import vger_jax.udf.train as train

    out = tmp_path / "run"
    original = train.Checkpointer.save
    calls = {"n": 0}

    def crash_after_first(self, *args, **kwargs):
        original(self, *args, **kwargs)
        calls["n"] += 1
        if calls["n"] == 1:
            raise KeyboardInterrupt("simulated crash")

    monkeypatch.setattr(train.Checkpointer, "save", crash_after_first)
    with pytest.raises(KeyboardInterrupt):
        run_pipeline(None, out, _settings(arm=True), progress=False, log=_Log())
    assert not (out / "udf" / "udf.json").exists()
    assert json.loads((out / "manifest.json").read_text())["stages"]["cloud"]["status"] == "ran"
    monkeypatch.setattr(train.Checkpointer, "save", original)
    log = _Log()
    run_pipeline(None, out, _settings(arm=False), progress=False, log=log)
    assert log.status("cloud") == "cached"
    assert any("udf: running (resuming)" in line for line in log)
    reference = (finished_run[0] / "udf" / "udf_params.msgpack").read_bytes()
    assert (out / "udf" / "udf_params.msgpack").read_bytes() == reference
    assert not (out / "previous").exists()


def test_given_image_replaces_frame_zero_and_conversions_are_recorded(tmp_path):
    rgba = np.zeros((80, 120, 4), np.uint8)
    rgba[..., 0] = 200
    rgba[..., 3] = 255
    rgba[:10, :10, 3] = 0
    Image.fromarray(rgba, "RGBA").save(tmp_path / "photo.png")
    out = tmp_path / "run"
    settings = _settings(udf_steps=50, rollout_steps=20, n_starts=1, single_view="none")
    with pytest.warns(UserWarning, match="RGBA"):
        manifest = run_pipeline(tmp_path / "photo.png", out, settings, progress=False, log=_Log())
    notes = manifest["stages"]["input"]["notes"]
    assert any("RGBA" in n for n in notes) and any("resized 120x80 to 64x64" in n for n in notes)
    frame0 = np.asarray(Image.open(out / "video" / "frames" / "000.png"))
    assert frame0.shape == (64, 64, 3) and frame0[32, 32, 0] == 200
    assert manifest["stages"]["single_view"]["status"] == "skipped"


def test_load_image_converts_grayscale_and_16_bit(tmp_path):
    Image.fromarray(np.full((40, 50), 77, np.uint8), "L").save(tmp_path / "gray.png")
    with pytest.warns(UserWarning, match="converted L to RGB"):
        image = load_image(tmp_path / "gray.png")
    assert image.rgb.shape == (40, 50, 3) and np.all(image.rgb == 77)
    Image.fromarray(np.full((40, 50), 4000, np.uint16)).save(tmp_path / "deep.png")
    with pytest.warns(UserWarning, match="grayscale"):
        deep = load_image(tmp_path / "deep.png")
    assert deep.rgb.dtype == np.uint8 and deep.rgb.max() == 255


@pytest.mark.parametrize("content, message", [(b"not an image at all", "not an image"), (None, "no such image")])
def test_bad_image_files_are_named(tmp_path, content, message):
    path = tmp_path / "photo.jpg"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(PipelineError, match=message) as err:
        load_image(path)
    assert "photo.jpg" in str(err.value)


def test_tiny_image_refused_and_huge_image_resized(tmp_path):
    Image.fromarray(np.zeros((8, 8, 3), np.uint8)).save(tmp_path / "tiny.png")
    with pytest.raises(PipelineError, match="8x8 pixels"):
        load_image(tmp_path / "tiny.png")
    huge = np.random.default_rng(0).integers(0, 255, (3000, 4000, 3), dtype=np.uint8)
    small, note = resize_image(huge, 576, 576)
    assert small.shape == (576, 576, 3) and "4000x3000" in note


def test_bad_settings_name_the_problem():
    with pytest.raises(PipelineError, match="unknown video backend 'sora'"):
        RunSettings(video="sora", scene=SCENE)
    with pytest.raises(PipelineError, match="unknown fusion backend"):
        RunSettings(fusion="colmap", scene=SCENE)
    with pytest.raises(PipelineError, match="pass --scene"):
        RunSettings()
    with pytest.raises(PipelineError, match="unknown scene"):
        RunSettings(scene="kitchen")
    with pytest.raises(PipelineError, match="arm needs geometry in metres"):
        RunSettings(video="seva", fusion="dust3r", run_arm=True)
    with pytest.raises(PipelineError, match=r"unknown scene.*; k_frames = 30 exceeds n_frames"):  # every error at once
        RunSettings(scene="kitchen", k_frames=30)
    with pytest.raises(PipelineError, match="udf.seed = 3 differs from seed = 1"):
        RunSettings(scene=SCENE, seed=1, udf=_udf(seed=3))


def _udf(**changes):
    from vger_jax.udf import UDFConfig

    return UDFConfig.quick(**changes)


def test_settings_round_trip_through_the_manifest_form_and_unknown_keys_are_refused():
    s = _settings(
        arm=True,
        uncertainty_radius=0.05,
        goal=(0.1, 0.2, 0.3),
        weights=(("dust3r", "/m/d.pth"), ("seva.vae", "/m/vae")),
    )
    d = json.loads(json.dumps(s.to_dict()))  # through JSON, as in manifest.json
    assert d["udf"]["steps"] == 150 and d["rollout"]["uncertainty_radius"] == 0.05 and d["arm"]["policy"]["gain"] == 2.0
    assert d["weights"] == {"dust3r": "/m/d.pth", "seva.vae": "/m/vae"}
    assert RunSettings.from_dict(d) == s
    for bad, where in (
        ({**d, "udf_steps": 3}, "udf_steps"),
        ({**d, "udf": {**d["udf"], "widht": 3}}, "widht"),
        ({**d, "arm": {**d["arm"], "control": {**d["arm"]["control"], "dampign": 1}}}, "dampign"),
    ):
        with pytest.raises(PipelineError, match=where):
            RunSettings.from_dict(bad)


def test_run_seed_seeds_the_udf_and_presets_name_their_recipe():
    s = RunSettings.paper(scene=SCENE, seed=4)
    assert s.udf.seed == 4 and s.udf_preset == "paper" and RunSettings.quick(scene=SCENE).udf_preset == "quick"
    assert RunSettings.smoke(scene=SCENE).udf_preset == "custom"
    assert RunSettings.preset("smoke", scene=SCENE) == RunSettings.smoke(scene=SCENE)


def test_no_point_above_the_confidence_threshold_suggests_one(tmp_path):
    with pytest.raises(PipelineError, match=r"try threshold=.* or percentile=50"):
        run_pipeline(None, tmp_path / "run", _settings(confidence_threshold=2.0), progress=False, log=_Log())
    manifest = json.loads((tmp_path / "run" / "manifest.json").read_text())
    assert manifest["stages"]["reconstruction"]["status"] == "ran" and "cloud" not in manifest["stages"]


def test_folder_of_other_files_is_refused(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(PipelineError, match="not a vger run"):
        run_pipeline(None, tmp_path, _settings(), progress=False, log=_Log())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]


def test_cli_run_exits_2_on_a_bad_image(tmp_path, capsys):
    from vger_jax.cli import main

    (tmp_path / "x.png").write_text("hello")
    assert main(["run", str(tmp_path / "x.png"), "--scene", SCENE, "--out", str(tmp_path / "run")]) == 2
    assert "not an image" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["run", "--fusion", "colmap", "--scene", SCENE]) == 2


def test_uncertainty_radius_reruns_only_the_rollout_and_zero_is_the_paper(finished_run, tmp_path):
    import shutil

    from vger_jax.uncertainty import load_point_uncertainty

    out = tmp_path / "copy"
    shutil.copytree(finished_run[0], out)
    points, u, meta = load_point_uncertainty(out / "cloud")
    assert len(points) == finished_run[1]["stages"]["cloud"]["n_points_kept"] and 0 <= u.min() <= u.max() <= 1
    assert meta["synthetic"] is True
    log = _Log()
    run_pipeline(None, out, _settings(arm=True, uncertainty_radius=0.05), progress=False, log=log)
    assert log.status("udf") == "cached" and log.status("rollout") == "running"
    metrics = json.loads((out / "rollout" / "rollout_metrics.json").read_text())
    assert metrics["uncertainty_radius"] == 0.05
    paper = json.loads((finished_run[0] / "rollout" / "rollout_metrics.json").read_text())
    assert paper["uncertainty_radius"] == 0.0
    assert metrics["per_trajectory"]["start"] == paper["per_trajectory"]["start"]
    with (
        np.load(out / "rollout" / "trajectories.npz") as a,
        np.load(finished_run[0] / "rollout" / "trajectories.npz") as b,
    ):
        assert not np.array_equal(a["trajectories"], b["trajectories"])  # the policy saw f - r u(x), not f


@pytest.mark.parametrize("backend, variable", [("vggt", "VGER_VGGT_WEIGHTS"), ("dust3r", "VGER_DUST3R_WEIGHTS")])
def test_missing_weights_fail_before_anything_is_written(tmp_path, monkeypatch, capsys, backend, variable):
    from vger_jax.cli import main
    from vger_jax.host.adapters import MissingWeightsError

    monkeypatch.delenv(variable, raising=False)
    with pytest.raises(MissingWeightsError, match=variable):
        run_pipeline(None, tmp_path / "run", _settings(fusion=backend), progress=False, log=_Log())
    assert not (tmp_path / "run").exists()
    missing = tmp_path / "nowhere.pth"
    assert (
        main(
            [
                "run",
                "--scene",
                SCENE,
                "--fusion",
                backend,
                "--weights",
                f"{backend}={missing}",
                "--out",
                str(tmp_path / "run"),
            ]
        )
        == 2
    )
    assert "nowhere.pth" in capsys.readouterr().err and not (tmp_path / "run").exists()


def test_backend_options_come_from_dotted_weights_entries():
    from vger_jax.pipeline import backend_settings

    s = RunSettings(
        video="seva",
        fusion="dust3r",
        weights=(("seva", "/m/seva"), ("seva.vae", "/m/vae"), ("dust3r.repo", "/src/dust3r")),
        torch_device="cuda:1",
    )
    assert backend_settings(s, "seva") == {"weights": "/m/seva", "vae": "/m/vae", "device": "cuda:1"}
    assert backend_settings(s, "dust3r") == {"weights": None, "repo": "/src/dust3r", "device": "cuda:1"}


def test_a_stage_folder_deleted_by_hand_is_recomputed(finished_run, tmp_path):
    import shutil

    out = tmp_path / "copy"
    shutil.copytree(finished_run[0], out)
    shutil.rmtree(out / "rollout")
    log = _Log()
    run_pipeline(None, out, _settings(arm=True), progress=False, log=log)
    assert log.status("rollout") == "running" and log.status("udf") == "cached"
    assert (out / "rollout" / "trajectories.npz").is_file() and not (out / "previous").exists()


def test_the_rollout_stage_takes_values_and_reads_no_file_of_its_own(finished_run, tmp_path, monkeypatch):
    """Stages pass values: the rollout gets the fitted field in memory, and a re-run of the
    rollout (its setting changed) opens neither the trajectories it writes nor anything of rollout/."""
    import inspect
    import shutil

    from vger_jax.pipeline import stages

    params = inspect.signature(stages.rollout_stage).parameters
    assert params["fitted"].annotation in ("FittedField", stages.FittedField)
    out = tmp_path / "copy"
    shutil.copytree(finished_run[0], out)
    opened = []
    real_load = np.load

    def recording_load(file, *args, **kwargs):
        if not any("] report:" in line for line in log):  # the report and scene.viser read the whole folder
            opened.append(str(file))
        return real_load(file, *args, **kwargs)

    log = _Log()
    monkeypatch.setattr(np, "load", recording_load)
    run_pipeline(None, out, _settings(arm=True, rollout_steps=110), progress=False, log=log)
    assert log.status("rollout") == "running"
    assert not [p for p in opened if "trajectories.npz" in p and "/rollout/" in p and "previous" not in p], opened


def test_a_second_process_on_the_run_folder_fails_at_once(tmp_path):
    from vger_jax.storage import RunFolderBusy, run_folder_lock

    out = tmp_path / "run"
    with run_folder_lock(out, command="another vger run"), pytest.raises(RunFolderBusy, match="in use by"):
        run_pipeline(None, out, _settings(), progress=False, log=_Log())
    assert not (out / "manifest.json").exists()


# --------------------------------------------------------------------------- motion and exports

# As tests/test_export.py: marching cubes interpolates linearly along a grid edge, so the
# fitted SIREN at a vertex misses the level by a fraction of a grid step h (max there 0.25 h).
RUN_MESH_TOLERANCE_CELLS = 0.5


def test_run_folder_holds_the_motion_and_the_exports(finished_run):
    from vger_jax.pipeline import motion
    from vger_jax.udf.model import UDF
    from vger_jax.viz.animation import read_animation

    out, _, _ = finished_run
    for name in ("video/video.gif", "video/video.mp4"):
        frames = read_animation(out / name)
        assert frames.shape == (6, 64, 64, 3), (name, frames.shape)  # every rendered frame, at its size
    first = np.asarray(Image.open(out / "video" / "frames" / "000.png"))
    assert np.abs(read_animation(out / "video/video.gif")[0].astype(int) - first).mean() < 8  # palette error only
    for name in ("rollout/rollout.gif", "arm/arm.gif"):
        frames = read_animation(out / name)
        width, height = motion.ANIMATION_SIZE
        assert 2 <= len(frames) <= motion.ANIMATION_FRAMES and frames.shape[1:] == (height, width, 3), name
        assert np.any(frames[0] != frames[-1])  # it moves
    transforms = json.loads((out / "video" / "transforms.json").read_text())
    assert {"fl_x", "fl_y", "cx", "cy", "w", "h", "frames"} <= set(transforms)
    assert len(transforms["frames"]) == 6 and transforms["vger_jax"]["synthetic"] is True
    for frame in transforms["frames"]:
        assert (out / "video" / frame["file_path"]).is_file()
        assert np.asarray(frame["transform_matrix"]).shape == (4, 4)
    import trimesh

    mesh = trimesh.load(out / "udf" / "udf_mesh.ply", force="mesh", process=False)
    vertices = np.asarray(mesh.vertices, np.float32)
    assert len(vertices) > 0 and len(mesh.faces) > 0
    udf = UDF.load(out / "udf")
    lo, hi = (
        np.asarray(udf.center) - udf.scale * udf.config.box_margin,
        np.asarray(udf.center) + udf.scale * udf.config.box_margin,
    )
    spacing = float(np.max(hi - lo)) / (motion.MESH_RESOLUTION - 1)
    error = np.abs(np.asarray(udf(vertices)) - 2 * spacing) / spacing  # default level: two grid steps
    assert error.max() <= RUN_MESH_TOLERANCE_CELLS, error.max()
    assert (out / "scene.viser").stat().st_size > 0 and "__VISER_EMBED_DATA__" in (out / "scene.html").read_text()
    report = (out / "report.md").read_text()
    section = report.split("## Motion and exports", 1)[1].split("\n## ", 1)[0]
    assert "synthetic" in section
    for name in (
        "video/video.mp4",
        "video/video.gif",
        "video/transforms.json",
        "udf/udf_mesh.ply",
        "rollout/rollout.gif",
        "arm/arm.gif",
        "scene.viser",
        "scene.html",
    ):
        assert f"]({name})" in section, name
    for name in ("video/video.gif", "rollout/rollout.gif", "arm/arm.gif"):
        assert re.search(rf"!\[[^\]]*\]\({re.escape(name)}\)", section), name


def test_a_deleted_motion_file_is_rewritten_and_its_stage_stays_cached(finished_run, tmp_path):
    import shutil

    out = tmp_path / "copy"
    shutil.copytree(finished_run[0], out)
    kept = (out / "video" / "video.mp4").stat().st_mtime_ns
    (out / "rollout" / "rollout.gif").unlink()
    (out / "udf" / "udf_mesh.ply").unlink()
    log = _Log()
    run_pipeline(None, out, _settings(arm=True), progress=False, log=log)
    assert all(log.status(s) == "cached" for s in ("video", "udf", "rollout", "arm"))
    assert (out / "rollout" / "rollout.gif").is_file() and (out / "udf" / "udf_mesh.ply").is_file()
    assert (out / "video" / "video.mp4").stat().st_mtime_ns == kept  # present files are not redone
    assert any("wrote rollout/rollout.gif" in line for line in log) and any("udf/udf_mesh.ply" in line for line in log)


def test_run_from_its_manifest_gives_the_same_stage_keys(finished_run, tmp_path, capsys):
    """`vger run --from-manifest` rebuilds the run's settings: in a copy of the run every stage
    key matches, so nothing is recomputed (and a fresh folder would get these keys)."""
    import shutil

    from vger_jax.cli import main

    out, manifest, _ = finished_run
    new = tmp_path / "again"
    shutil.copytree(out, new)
    (new / "manifest.json").unlink()
    assert main(["run", "--from-manifest", str(out / "manifest.json"), "--out", str(new)]) == 0
    again = json.loads((new / "manifest.json").read_text())
    assert again["settings"] == json.loads((out / "manifest.json").read_text())["settings"]
    stages_ = ("input", "video", "reconstruction", "cloud", "single_view", "udf", "rollout", "arm")
    assert {s: again["stages"][s]["key"] for s in stages_} == {s: manifest["stages"][s]["key"] for s in stages_}
    assert all(again["stages"][s]["status"] == "cached" for s in stages_)
    assert main(["run", "--from-manifest", str(out / "manifest.json"), "--udf.steps", "3"]) == 2
    assert "drop --udf.steps 3" in capsys.readouterr().err
    assert main(["run", "--from-manifest", str(tmp_path / "nowhere.json")]) == 2
    assert "no manifest" in capsys.readouterr().err


def test_vger_export_commands_on_a_run_folder(finished_run, tmp_path, capsys):
    from vger_jax.cli import main
    from vger_jax.storage import run_folder_lock

    out, _, _ = finished_run
    assert main(["export", "mesh", str(out / "udf"), "--out", str(tmp_path / "m.obj"), "--resolution", "24"]) == 0
    import trimesh

    assert len(trimesh.load(tmp_path / "m.obj", force="mesh", process=False).vertices) > 0
    assert main(["export", "transforms", str(out / "video"), "--out", str(tmp_path)]) == 0
    t = json.loads((tmp_path / "transforms.json").read_text())
    assert all((tmp_path / f["file_path"]).is_file() for f in t["frames"])
    assert main(["export", "scene", str(out), "--out", str(tmp_path / "s.viser"), "--resolution", "16"]) == 0
    assert (tmp_path / "s.viser").is_file() and (tmp_path / "scene.html").is_file()
    capsys.readouterr()
    assert main(["export", "mesh", str(out), "--out", str(tmp_path / "x.ply")]) == 2  # the run, not its udf/
    assert "no udf.json" in capsys.readouterr().err
    assert main(["export", "mesh", str(tmp_path / "missing"), "--out", str(tmp_path / "x.ply")]) == 2
    assert main(["export", "mesh", str(out / "udf"), "--out", str(tmp_path / "x.stl")]) == 2
    assert main(["export", "transforms", str(out / "udf")]) == 2
    assert not (tmp_path / "x.ply").exists()
    with run_folder_lock(out, command="test"):  # into the run folder: waits for no one, fails at once
        assert main(["export", "transforms", str(out / "video")]) == 2
    assert "is in use by" in capsys.readouterr().err


def test_compare_policies_runs_the_paper_policy_on_the_same_starts(finished_run, tmp_path):
    """rollout.compare_policies: the other policy (here the paper's) on the same starts, in
    rollout/compare/, in the manifest and side by side in the report; only the rollout re-runs."""
    import shutil

    out = tmp_path / "copy"
    shutil.copytree(finished_run[0], out)
    base = _settings(arm=True)
    log = _Log()
    manifest = run_pipeline(
        None, out, base.replace(rollout=base.rollout.replace(compare_policies=True)), progress=False, log=log
    )
    assert log.status("udf") == "cached" and log.status("rollout") == "running"
    main_m = json.loads((out / "rollout" / "rollout_metrics.json").read_text())
    other_m = json.loads((out / "rollout" / "compare" / "rollout_metrics.json").read_text())
    assert main_m["policy"]["guidance"] == "geodesic" and other_m["policy"]["guidance"] == "none"
    assert main_m["per_trajectory"]["start"] == other_m["per_trajectory"]["start"]
    assert manifest["stages"]["rollout"]["compare"]["policy"]["guidance"] == "none"
    report = (out / "report.md").read_text()
    assert "## The paper's policy and the guided one" in report and "rollout/compare/rollout.png" in report
    assert (out / "rollout" / "compare" / "rollout.png").is_file()
