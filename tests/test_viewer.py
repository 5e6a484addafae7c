"""``vger view``: loading run folders (whole, partial, bare stage folders, nothing there), the
UDF grids against an analytic sphere, and the page itself in a real headless browser
(Debian chromium through playwright): it loads, draws, reacts to its GUI and logs no error."""

import json
import shutil
import time
from pathlib import Path

import jax
import numpy as np
import pytest

from vger_jax.cloud import PointCloud, save_cloud
from vger_jax.commands.view import view_command
from vger_jax.policy.fields import sphere
from vger_jax.storage import atomic_save_npz, atomic_write_json
from vger_jax.udf import UDFConfig
from vger_jax.udf.model import init_udf
from vger_jax.viz.viewer import (
    SLICE_PLANES,
    NothingToViewError,
    grid_axes,
    isosurface,
    load_view_data,
    serve_viewer,
    slice_values,
    udf_volume,
)

CHROMIUM = Path("/usr/bin/chromium")
CLOUD_RGB = (230, 30, 200)  # magenta: a colour nothing else on the page has
SPHERE_CENTER, SPHERE_RADIUS = np.array([0.05, -0.1, 0.4]), 0.3
ROBOT_RADIUS = 0.02
ARM_STEPS = 30
START_TIMEOUT_S = 60.0  # a fresh interpreter importing jax and viser on a busy 2-core machine


def _sphere_points(n=1500, seed=0):
    d = np.random.default_rng(seed).normal(size=(n, 3))
    return (SPHERE_CENTER + SPHERE_RADIUS * d / np.linalg.norm(d, axis=-1, keepdims=True)).astype(np.float32)


def _write_cloud(path, seed=0):
    points = _sphere_points(seed=seed)
    save_cloud(path, PointCloud(points=points, colors=np.tile(np.array(CLOUD_RGB, np.uint8), (len(points), 1))))
    return points


def _write_udf(directory, points):
    """A small untrained SIREN (the viewer only needs a callable field and its files)."""
    init_udf(jax.random.key(0), UDFConfig(hidden_layers=2, width=16)).save(directory, training_points=points)
    atomic_write_json(directory / "metrics.json", {"synthetic": True})


def _write_rollout(directory, udf_dir=None):
    """Two straight trajectories with the keys ``rollout_command`` writes: the first arrives
    and stays clear, the second never arrives."""
    goal = np.array([0.6, 0.5, 0.5])
    starts = np.array([[-0.5, -0.5, 0.2], [-0.5, 0.5, 0.8]])
    t = np.linspace(0.0, 1.0, 41)[None, :, None]
    ends = np.array([goal, [0.0, 0.6, 0.8]])
    trajectories = starts[:, None] + t * (ends - starts)[:, None]
    atomic_save_npz(
        directory / "trajectories.npz",
        trajectories=trajectories,
        starts=starts,
        goal=goal,
        reached_step=np.array([40, -1]),
        path_length=np.linalg.norm(ends - starts, axis=-1),
        min_distance=np.array([0.1, 0.15]),
        dt=np.asarray(0.02),
    )
    atomic_write_json(
        directory / "rollout_metrics.json", {"udf_dir": str(udf_dir) if udf_dir else None, "robot_radius": ROBOT_RADIUS}
    )


def _write_arm(directory, n_spheres, model="planar3"):
    """Arm files with the keys ``arm_command`` writes: a chain of spheres swinging about z."""
    steps = ARM_STEPS
    angle = np.linspace(0.0, 1.0, steps + 1)
    reach = np.linspace(0.1, 0.6, n_spheres)
    spheres = np.stack(
        [
            reach[None] * np.cos(angle)[:, None],
            reach[None] * np.sin(angle)[:, None],
            np.full((steps + 1, n_spheres), 0.3),
        ],
        axis=-1,
    )[None]
    ee = spheres[:, :, -1]
    atomic_save_npz(
        directory / "arm_trajectories.npz",
        goal=ee[0, -1],
        starts=np.zeros((1, 3)),
        dt=np.asarray(0.01),
        joints=np.zeros((1, steps + 1, 3)),
        joint_velocities=np.zeros((1, steps, 3)),
        ee_path=ee,
        sphere_paths=spheres,
        clearance=np.ones((1, steps + 1, n_spheres)),
        task_path=ee,
        mode=np.asarray("whole_arm"),
        compare_ee_path=ee + 0.02,
        compare_mode=np.asarray("ee"),
    )
    atomic_write_json(directory / "arm_metrics.json", {"model": model, "avoidance": "whole_arm"})
    return spheres


def _planar3_spheres() -> int:
    from vger_jax.arm.model import load_arm

    return int(load_arm("planar3").sphere_radius.size)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("run")
    points = _write_cloud(root / "cloud" / "cloud.ply")
    _write_udf(root / "udf", points)
    (root / "rollout").mkdir()
    _write_rollout(root / "rollout")
    (root / "arm").mkdir()
    _write_arm(root / "arm", _planar3_spheres())
    atomic_write_json(root / "manifest.json", {"synthetic": True, "backends": {"video": "rendered (synthetic)"}})
    return root


# --- loading ----------------------------------------------------------------------------


def test_importing_the_viewer_loads_no_viewer_library():
    import subprocess
    import sys

    code = (
        "import sys, vger_jax, vger_jax.viz.viewer; "
        "print([m for m in ('viser', 'open3d', 'matplotlib', 'playwright', 'mujoco') if m in sys.modules])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "[]"


def test_whole_run_folder(run_dir):
    data = load_view_data(run_dir)
    assert data.parts() == ["fused cloud", "UDF training points", "UDF", "rollouts", "arm"]
    assert data.synthetic is True
    np.testing.assert_array_equal(data.clouds["fused cloud"].points, _sphere_points())
    assert np.all(data.clouds["fused cloud"].colors == CLOUD_RGB)
    assert data.rollout.success.tolist() == [True, False]
    assert data.rollout.robot_radius == ROBOT_RADIUS
    assert data.arm.sphere_radius.shape == (data.arm.sphere_paths.shape[2],)
    assert data.arm.compare_mode == "ee" and data.arm.mode == "whole_arm"
    assert "no single-view cloud" in data.notes
    lo, hi = data.bounds()
    every = np.concatenate([data.clouds["fused cloud"].points, data.rollout.trajectories.reshape(-1, 3)])
    assert np.all(every >= lo) and np.all(every <= hi)


def test_partial_run_folders(tmp_path):
    _write_cloud(tmp_path / "cloud" / "cloud.ply")
    data = load_view_data(tmp_path)
    assert data.parts() == ["fused cloud"] and data.udf is None and data.synthetic is None
    assert {"no UDF", "no rollouts", "no arm"} <= set(data.notes)
    _write_cloud(tmp_path / "single_view" / "cloud.ply", seed=1)
    (tmp_path / "rollout").mkdir()
    _write_rollout(tmp_path / "rollout")
    data = load_view_data(tmp_path)
    assert data.parts() == ["fused cloud", "single-view cloud", "rollouts"]
    np.testing.assert_array_equal(data.clouds["single-view cloud"].points, _sphere_points(seed=1))


def test_bare_stage_folders(tmp_path):
    points = _sphere_points()
    _write_udf(tmp_path / "fit", points)
    fit = load_view_data(tmp_path / "fit")
    assert fit.parts() == ["UDF training points", "UDF"] and fit.synthetic is True
    np.testing.assert_array_equal(fit.clouds["UDF training points"].points, points)
    assert np.asarray(fit.udf(np.zeros((2, 3), np.float32))).shape == (2,)

    (tmp_path / "ro").mkdir()
    _write_rollout(tmp_path / "ro", udf_dir=tmp_path / "fit")
    rollout = load_view_data(tmp_path / "ro")
    assert rollout.parts() == ["UDF training points", "UDF", "rollouts"]
    assert rollout.udf_dir == tmp_path / "fit" and any("named in rollout_metrics.json" in n for n in rollout.notes)

    shutil.rmtree(tmp_path / "fit")  # the recorded UDF is gone: the trajectories still show
    assert load_view_data(tmp_path / "ro").parts() == ["rollouts"]

    (tmp_path / "arm").mkdir()
    _write_arm(tmp_path / "arm", n_spheres=5, model="no_such_arm")
    arm = load_view_data(tmp_path / "arm")
    assert arm.parts() == ["arm"] and arm.arm.sphere_radius is None
    assert any("no_such_arm" in n for n in arm.notes)


def test_udf_is_drawn_over_the_box_it_was_fitted_on(tmp_path):
    """Points reach beyond the UDF's training box (centre ± scale · box_margin): the grid
    stops at that box, the rest of the view does not."""
    import dataclasses

    import jax.numpy as jnp

    config = UDFConfig(hidden_layers=2, width=16)
    center, scale = np.array([0.1, 0.0, 0.3]), 0.25
    udf = dataclasses.replace(
        init_udf(jax.random.key(0), config),
        center=jnp.asarray(center, jnp.float32),
        scale=jnp.asarray(scale, jnp.float32),
    )
    udf.save(tmp_path / "udf", training_points=_sphere_points())
    data = load_view_data(tmp_path)
    lo, hi = data.bounds()
    udf_lo, udf_hi = data.udf_box()
    half = scale * config.box_margin
    np.testing.assert_allclose(udf_lo, np.maximum(lo, center - half), rtol=1e-6)
    np.testing.assert_allclose(udf_hi, np.minimum(hi, center + half), rtol=1e-6)
    assert np.all(udf_hi - udf_lo < hi - lo)


def test_nothing_to_view_names_the_folder(tmp_path):
    (tmp_path / "empty" / "udf").mkdir(parents=True)
    (tmp_path / "empty" / "manifest.json").write_text(json.dumps({"synthetic": True}))
    with pytest.raises(NothingToViewError, match=r"empty: nothing to view"):
        load_view_data(tmp_path / "empty")
    with pytest.raises(NothingToViewError, match="empty: nothing to view"):
        view_command(tmp_path / "empty")  # fails before serving anything
    with pytest.raises(FileNotFoundError, match="missing: no such folder"):
        load_view_data(tmp_path / "missing")


def test_cli_exits_2_naming_the_folder(tmp_path, capsys):
    from vger_jax.cli import main

    (tmp_path / "nothing_here").mkdir()
    assert main(["view", str(tmp_path / "nothing_here")]) == 2
    assert "nothing_here: nothing to view" in capsys.readouterr().err


@pytest.mark.parametrize("sigint_ignored", [False, True])
def test_view_command_serves_until_ctrl_c(run_dir, sigint_ignored):
    """The blocking command in its own process: prints the URL, serves the page there, and
    stops cleanly (exit 0) on SIGINT, also when it inherits SIGINT ignored (started in the
    background by a non-interactive shell, as CI does). A bare rollout folder keeps it light."""
    import queue
    import signal
    import subprocess
    import sys
    import threading
    import urllib.request

    # The command logs its lines; the CLI's handler (vger_jax.cli.configure_logging) shows them.
    # faulthandler on SIGUSR1: if it does not stop, the failure shows where every thread is.
    code = (
        "import faulthandler, signal; faulthandler.register(signal.SIGUSR1, all_threads=True); "
        "from vger_jax.cli import configure_logging; from vger_jax.commands.view import view_command; "
        f"configure_logging(); view_command({str(run_dir / 'rollout')!r}, port=0)"
    )
    ignore = (lambda: signal.signal(signal.SIGINT, signal.SIG_IGN)) if sigint_ignored else None
    proc = subprocess.Popen(
        [sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, preexec_fn=ignore
    )
    lines: queue.Queue = queue.Queue()
    reader = threading.Thread(target=lambda: [lines.put(line) for line in proc.stdout], daemon=True)
    reader.start()
    seen = []
    try:
        while not any("vger view: open http://" in line for line in seen):
            seen.append(lines.get(timeout=START_TIMEOUT_S))
        url = seen[-1].split("open ", 1)[1].split()[0]
        assert "rollouts" in "".join(seen)
        with urllib.request.urlopen(url, timeout=START_TIMEOUT_S) as response:
            assert response.status == 200 and b"<html" in response.read().lower()
        proc.send_signal(signal.SIGINT)
        try:
            status = proc.wait(timeout=START_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGUSR1)  # dump the threads' stacks into the output, then fail with it
            time.sleep(3.0)
            proc.kill()
            reader.join(timeout=START_TIMEOUT_S)
            while not lines.empty():
                seen.append(lines.get())
            output = "".join(seen)
            pytest.fail(f"vger view did not stop within {START_TIMEOUT_S:.0f} s of SIGINT; its output:\n{output}")
    finally:
        if proc.poll() is None:
            proc.kill()
    reader.join(timeout=START_TIMEOUT_S)  # the pipe closes when the process has exited
    while not lines.empty():
        seen.append(lines.get())
    output = "".join(seen)
    assert status == 0 and "vger view: stopped" in output, output


def test_corrupt_files_are_named(tmp_path):
    (tmp_path / "rollout").mkdir()
    (tmp_path / "rollout" / "trajectories.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match=r"trajectories\.npz: not a readable \.npz"):
        load_view_data(tmp_path)
    atomic_save_npz(tmp_path / "rollout" / "trajectories.npz", trajectories=np.zeros((1, 3, 3)))
    with pytest.raises(ValueError, match=r"trajectories\.npz: missing arrays"):
        load_view_data(tmp_path)


# --- the UDF on grids, against an analytic sphere ---------------------------------------


def test_isosurface_of_a_sphere_field():
    """The level set {|‖x − c‖ − r| = L} is two spheres of radii r ± L. Box and centre are
    asymmetric so a swapped axis would move the vertices off them."""
    field = sphere(SPHERE_CENTER, SPHERE_RADIUS)
    lo, hi = SPHERE_CENTER - [0.45, 0.5, 0.42], SPHERE_CENTER + [0.5, 0.46, 0.55]
    volume, axes = udf_volume(field, lo, hi, resolution=48)
    h = axes[0][1] - axes[0][0]
    assert volume.shape == tuple(len(a) for a in axes)
    np.testing.assert_allclose(axes[1][1] - axes[1][0], h)
    level = 0.1
    vertices, faces = isosurface(volume, axes, level)
    radius = np.linalg.norm(vertices - SPHERE_CENTER, axis=-1)
    error = np.minimum(np.abs(radius - (SPHERE_RADIUS + level)), np.abs(radius - (SPHERE_RADIUS - level)))
    # Linear interpolation along grid edges of a field with curvature 1/R: error ~ h²/R.
    vertex_tolerance = 0.1 * h
    assert error.max() < vertex_tolerance
    tri = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=-1).sum()
    expected = 4 * np.pi * ((SPHERE_RADIUS + level) ** 2 + (SPHERE_RADIUS - level) ** 2)
    area_tolerance = 0.02  # relative: marching-cubes triangles are inscribed in the surface
    assert abs(area - expected) / expected < area_tolerance
    empty_vertices, empty_faces = isosurface(volume, axes, float(volume.max()) + 1.0)
    assert empty_vertices.shape == (0, 3) and empty_faces.shape == (0, 3)


@pytest.mark.parametrize("axis", ["x", "y", "z"])
def test_slice_image_lies_where_it_is_drawn(axis):
    """viser draws pixel (row, col) of an image of size (W, H) at local (u, v, 0) with u from
    −W/2 (col 0) to W/2 and v from −H/2 (row 0) to H/2 (seen in a browser: an image with
    distinct corner colours beside markers at known positions); the slice node maps local to
    world by centre + R [u, v, 0]. The distance sampled for each pixel must be the analytic
    one at the point where that pixel is drawn."""
    field = sphere(SPHERE_CENTER, SPHERE_RADIUS)
    lo, hi = np.array([-0.6, -0.4, 0.0]), np.array([0.5, 0.7, 0.9])
    position = 0.33
    values = slice_values(field, axis, position, lo, hi, resolution=40)
    (u, v), rotation = SLICE_PLANES[axis]
    assert np.isclose(np.linalg.det(rotation), 1.0)
    rows, cols = values.shape
    width, height = hi[u] - lo[u], hi[v] - lo[v]
    center = 0.5 * (lo + hi)
    center["xyz".index(axis)] = position
    r, c = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    local = np.stack([(c / (cols - 1) - 0.5) * width, (r / (rows - 1) - 0.5) * height, np.zeros_like(r, float)], -1)
    world = center + local @ rotation.T
    expected = np.abs(np.linalg.norm(world - SPHERE_CENTER, axis=-1) - SPHERE_RADIUS)
    float32_tolerance = 1e-5
    np.testing.assert_allclose(values, expected, atol=float32_tolerance)


def test_grid_axes_cover_the_box():
    lo, hi = np.array([0.0, -1.0, 2.0]), np.array([1.0, 0.5, 2.2])
    axes = grid_axes(lo, hi, 11)
    h = 1.5 / 10  # the longest side (y) over resolution − 1
    assert len(axes[1]) == 11
    for i, a in enumerate(axes):
        np.testing.assert_allclose(np.diff(a), h)
        assert a[0] == lo[i] and a[-1] >= hi[i] - 1e-12


# --- the page in a real browser ---------------------------------------------------------

BROWSER_ARGS = [
    "--headless=new",
    "--no-sandbox",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-quic",
]
DRAW_TIMEOUT_S = 20.0
MIN_CANVAS_COLORS = 50  # distinct colours over the canvas of a drawn scene (a blank one has 1)
MIN_CLOUD_PIXELS = 200  # pixels of the cloud's colour once the surfaces above it are hidden
CLOUD_COLOR_DISTANCE = 60  # RGB distance within which a shaded point still counts as the cloud's colour
MIN_MOVED_PIXELS = 100  # canvas pixels that change when the arm moves from its first pose to its last


# Screenshots of the 3D canvas alone: the GUI panel and notices float over it as HTML, and
# their text and widgets would count as "drawn" pixels. Descendants may undo an inherited
# visibility: hidden, so this leaves exactly the canvases visible.
CANVAS_ONLY = "* { visibility: hidden !important; } canvas { visibility: visible !important; }"


def _canvas_pixels(page) -> np.ndarray:
    from io import BytesIO

    from PIL import Image

    shot = page.locator("canvas").first.screenshot(style=CANVAS_ONLY)
    return np.asarray(Image.open(BytesIO(shot)).convert("RGB"))


def _cloud_pixels(pixels: np.ndarray) -> int:
    return int((np.linalg.norm(pixels.astype(float) - CLOUD_RGB, axis=-1) < CLOUD_COLOR_DISTANCE).sum())


def _set_number(page, label: str, value) -> None:
    """Types ``value`` into the number box beside the slider labelled ``label``."""
    import re

    row = page.locator("label").filter(has_text=re.compile(f"^{re.escape(label)}$")).locator("xpath=ancestor::div[3]")
    box = row.locator("input.mantine-NumberInput-input")
    box.fill(str(value))
    box.press("Enter")


def _number(page, label: str) -> float:
    import re

    row = page.locator("label").filter(has_text=re.compile(f"^{re.escape(label)}$")).locator("xpath=ancestor::div[3]")
    return float(row.locator("input.mantine-NumberInput-input").input_value())


def _wait_for(predicate, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()  # an array (done), None (not yet) or a truth value (numpy's too)
        if isinstance(value, np.ndarray) or (value is not None and bool(value)):
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.25)


def test_page_draws_in_a_headless_browser(run_dir, tmp_path):
    if not CHROMIUM.exists():
        pytest.skip(f"{CHROMIUM} is absent (CI installs Debian chromium in .ci/run)")
    from playwright.sync_api import sync_playwright

    server = serve_viewer(run_dir, port=0)
    messages, page_errors = [], []
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=str(CHROMIUM), args=BROWSER_ARGS)
            try:
                page = browser.new_page(viewport={"width": 1100, "height": 750})
                page.on("console", lambda m: messages.append((m.type, m.text)))
                page.on("pageerror", lambda e: page_errors.append(str(e)))
                page.goto(f"http://127.0.0.1:{server.get_port()}/")
                page.wait_for_selector("canvas", timeout=DRAW_TIMEOUT_S * 1000)
                page.get_by_text("SYNTHETIC run").wait_for(timeout=DRAW_TIMEOUT_S * 1000)

                def drawn():
                    pixels = _canvas_pixels(page)
                    return pixels if len(np.unique(pixels.reshape(-1, 3), axis=0)) >= MIN_CANVAS_COLORS else None

                pixels = _wait_for(drawn, DRAW_TIMEOUT_S, "the scene to be drawn")
                assert pixels.reshape(-1, 3).std(0).max() > 10.0
                page.screenshot(path=tmp_path / "viewer.png")
                # The GUI drives the scene: hide the iso-surface and the slice, and the cloud's
                # own colour shows through.
                for label in ("iso-surface", "slice"):
                    page.get_by_label(label, exact=True).uncheck()
                _wait_for(
                    lambda: _cloud_pixels(_canvas_pixels(page)) >= MIN_CLOUD_PIXELS,
                    DRAW_TIMEOUT_S,
                    f"the cloud's colour {CLOUD_RGB} on the canvas",
                )
                # A new iso level re-runs marching cubes on the server: the count line follows.
                level = _number(page, "iso level d")
                page.get_by_text(f"at d = {level:.4g}").wait_for(timeout=DRAW_TIMEOUT_S * 1000)
                _set_number(page, "iso level d", round(1.25 * level, 5))
                page.get_by_text(f"at d = {level:.4g}").wait_for(state="detached", timeout=DRAW_TIMEOUT_S * 1000)
                assert _number(page, "iso level d") != level
                page.get_by_label("fused cloud", exact=False).uncheck()
                _wait_for(lambda: _cloud_pixels(_canvas_pixels(page)) == 0, DRAW_TIMEOUT_S, "the cloud to disappear")
                # The time slider moves the arm's spheres.
                before = _canvas_pixels(page)
                _set_number(page, "time step", ARM_STEPS)
                _wait_for(
                    lambda: (np.abs(_canvas_pixels(page).astype(int) - before).sum(-1) > 0).sum() >= MIN_MOVED_PIXELS,
                    DRAW_TIMEOUT_S,
                    "the arm to move",
                )
            finally:
                browser.close()
    finally:
        server.stop()
    # No error is benign: none is allowed. (The page's only non-log message is a warning,
    # three.js's "THREE.Clock: This module has been deprecated", from viser's bundled client.)
    errors = [text for kind, text in messages if kind == "error"]
    assert not page_errors and not errors, (page_errors, errors)
    assert any("Connected!" in text for kind, text in messages)  # the client reached the server


def test_capsule_poses_join_consecutive_spheres():
    from scipy.spatial.transform import Rotation

    from vger_jax.viz.viewer import capsule_poses

    centers = np.array([[0.0, 0.0, 0.0], [0.3, 0.4, 0.0], [0.3, 0.4, -1.0], [0.3, 0.4, 1.0], [0.3, 0.4, 1.0]])
    poses = capsule_poses(centers)
    assert len(poses) == len(centers) - 1
    for (mid, wxyz, length), p0, p1 in zip(poses, centers[:-1], centers[1:]):
        np.testing.assert_allclose(mid, 0.5 * (p0 + p1), atol=1e-12)
        assert length == pytest.approx(np.linalg.norm(p1 - p0), abs=1e-12)
        assert np.linalg.norm(wxyz) == pytest.approx(1.0, abs=1e-12)
        if length > 0:  # +z turned onto the pair's direction (float64 rotation, 1e-9)
            z = Rotation.from_quat([*wxyz[1:], wxyz[0]]).apply([0.0, 0.0, 1.0])
            np.testing.assert_allclose(z, (p1 - p0) / length, atol=1e-9)


def test_play_button_advances_the_time_slider_in_a_headless_browser(run_dir):
    if not CHROMIUM.exists():
        pytest.skip(f"{CHROMIUM} is absent (CI installs Debian chromium in .ci/run)")
    from playwright.sync_api import sync_playwright

    server = serve_viewer(run_dir, port=0)
    page_errors = []
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=str(CHROMIUM), args=BROWSER_ARGS)
            try:
                page = browser.new_page(viewport={"width": 1100, "height": 750})
                page.on("pageerror", lambda e: page_errors.append(str(e)))
                page.goto(f"http://127.0.0.1:{server.get_port()}/")
                page.get_by_text("SYNTHETIC run").wait_for(timeout=DRAW_TIMEOUT_S * 1000)
                assert _number(page, "time step") == 0
                page.get_by_role("button", name="play", exact=True).click()
                _wait_for(lambda: _number(page, "time step") >= 2, DRAW_TIMEOUT_S, "the time step to advance")
                page.get_by_role("button", name="pause", exact=True).click()
                time.sleep(1.0)  # a step already on its way may still arrive
                paused = _number(page, "time step")
                time.sleep(1.0)
                assert _number(page, "time step") == paused  # paused: the slider holds still
            finally:
                browser.close()
    finally:
        server.stop()
    assert not page_errors, page_errors
