"""The real-model adapters without torch: the pure-numpy conversions on arrays shaped like the
upstream outputs (synthetic geometry with a known answer), the weight and package errors,
image preparation, and the factories. torch is never imported (tests simulate it)."""

import subprocess
import sys
import types
import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import vger_jax.host.adapters as adapters
from vger_jax.host import (
    CONFIDENCE_KIND_DUST3R,
    CONFIDENCE_KIND_NONE,
    CONFIDENCE_KIND_VGGT,
    Cameras,
    Reconstructor,
    Video,
    VideoGenerator,
    filter_by_confidence,
    intrinsics_from_fov,
    look_at_c2w,
)
from vger_jax.host.adapters._common import (
    fit_side_limits,
    prepare_frames,
    read_png_frames,
    rigid_inverse,
    to_rgb_uint8,
    unproject_depth,
    write_png_frames,
)
from vger_jax.host.adapters.depth_anything import (
    HUB_PREPROCESSING,
    depth_anything_to_reconstruction,
    hub_input_shape,
    hub_preprocess,
    parse_checkpoint_name,
    read_hub_config,
    read_hub_preprocessing,
    relative_disparity_to_depth,
    resize_prediction,
    resolve_intrinsics,
)
from vger_jax.host.adapters.dust3r import dust3r_to_reconstruction
from vger_jax.host.adapters.seva import (
    cover_resize_and_crop,
    pixels_to_seva_intrinsics,
    seva_conditioning,
    seva_frames_to_video,
    seva_intrinsics_to_pixels,
)
from vger_jax.host.adapters.vggt import vggt_to_reconstruction

# float64 algebra on float64 inputs (inverse of an inverse, K round trips)
EXACT = 1e-12
# Points from float32 depth maps (VGGT/DUSt3R output dtype) of scenes ~3 m away: float32 keeps
# ~7 digits, so ~1e-6 m; 1e-5 m leaves a margin for the unprojection's arithmetic.
FLOAT32_POINT_TOL = 1e-5
# Reprojection of float32 points onto their pixel centres, pixels (focal ~500 px, depth ~3 m).
REPROJECTION_TOL_PX = 1e-3
# Resampling an image moves a one-pixel marker by at most the filter's support.
MARKER_TOL_PX = 1.5
# Bicubic (a = -0.75) reproduces constants exactly but an affine ramp only approximately:
# resampling a plane's disparity 392x518 -> 60x80 px moves points off the plane by < 1e-3
# of their depth (observed 2e-4 on the ramp itself).
BICUBIC_PLANE_RTOL = 1e-3

ENV_VARS = [
    "VGER_SEVA_WEIGHTS",
    "VGER_SEVA_VAE",
    "VGER_SEVA_CLIP",
    "VGER_DUST3R_WEIGHTS",
    "VGER_DUST3R_REPO",
    "VGER_VGGT_WEIGHTS",
    "VGER_DEPTH_ANYTHING_WEIGHTS",
    "VGER_DEPTH_ANYTHING_REPO",
]


@pytest.fixture
def clean_env(monkeypatch):
    for name in ENV_VARS + ["HF_HUB_OFFLINE", "TRANSFORMERS_OFFLINE"]:
        monkeypatch.delenv(name, raising=False)
    return monkeypatch


def _plane_scene(rng, S=3, W=40, H=30):
    """S cameras ~3 m from the plane z = 0.2 x + 0.1 y (normal n, offset 0), and per-pixel
    z-depth of the plane computed in the upstream (integer pixel centre) convention."""
    n = np.array([-0.2, -0.1, 1.0])
    eyes = np.stack([rng.uniform(-0.5, 0.5, S), rng.uniform(-0.5, 0.5, S), np.full(S, 3.0)], -1)
    c2w = look_at_c2w(eyes, np.zeros(3), up=(0.0, 1.0, 0.0))
    K_up = np.array([[450.0, 0.0, W / 2], [0.0, 470.0, H / 2], [0.0, 0.0, 1.0]])
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    rays_cam = np.stack([(u - K_up[0, 2]) / K_up[0, 0], (v - K_up[1, 2]) / K_up[1, 1], np.ones_like(u, float)], -1)
    depth = np.empty((S, H, W))
    for i in range(S):
        rays = rays_cam @ c2w[i, :3, :3].T
        depth[i] = -(eyes[i] @ n) / (rays @ n)  # plane n.x = 0, ray z-component 1 -> t = depth
    return n, c2w, np.repeat(K_up[None], S, 0), depth


def _on_plane_residual(points, n):
    return np.abs(points.astype(np.float64) @ n / np.linalg.norm(n))


def test_importing_the_adapters_imports_no_torch():
    code = (
        "import sys, vger_jax.host.adapters; "
        "print('torch' in sys.modules, 'PIL' in sys.modules, 'transformers' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["False", "False", "False"]


def test_rigid_inverse_round_trips_w2c_and_c2w(rng):
    R = Rotation.random(5, random_state=1).as_matrix()
    t = rng.normal(size=(5, 3))
    w2c = np.concatenate([R, t[..., None]], -1)  # (S, 3, 4) as VGGT returns
    c2w = rigid_inverse(w2c)
    assert c2w.shape == (5, 4, 4)
    np.testing.assert_allclose(c2w[:, :3, :3] @ w2c[:, :, :3], np.broadcast_to(np.eye(3), (5, 3, 3)), atol=EXACT)
    np.testing.assert_allclose(rigid_inverse(c2w)[:, :3], w2c, atol=EXACT)
    # The camera centre is where w2c sends to the origin.
    np.testing.assert_allclose(np.einsum("nij,nj->ni", R, c2w[:, :3, 3]) + t, 0.0, atol=EXACT)
    with pytest.raises(ValueError, match=r"\(\.\.\., 3, 4\)"):
        rigid_inverse(np.zeros((2, 3, 3)))


def test_vggt_depth_of_a_plane_lands_on_the_plane(rng):
    n, c2w, K_up, depth = _plane_scene(rng)
    S, H, W = depth.shape
    w2c = rigid_inverse(c2w)[:, :3].astype(np.float32)  # VGGT: (S, 3, 4) world-to-camera
    conf = (1.0 + np.exp(rng.normal(size=(S, H, W)))).astype(np.float32)
    colors = rng.integers(0, 256, (S, H, W, 3), dtype=np.uint8)
    recon = vggt_to_reconstruction(
        w2c, K_up.astype(np.float32), depth[..., None].astype(np.float32), conf, colors, source="vggt test"
    )
    assert recon.confidence_kind == CONFIDENCE_KIND_VGGT and not recon.synthetic
    assert len(recon) == S * H * W and np.bincount(recon.frame_index).tolist() == [H * W] * S
    assert _on_plane_residual(recon.points, n).max() < FLOAT32_POINT_TOL
    np.testing.assert_allclose(recon.cameras.c2w, c2w, atol=FLOAT32_POINT_TOL)
    # Upstream's principal point W/2 in integer-centred pixels is W/2 + 0.5 in ours.
    np.testing.assert_allclose(recon.cameras.K[:, :2, 2], K_up[:, :2, 2] + 0.5)
    for i in range(S):
        sel = recon.frame_index == i
        uv, _ = recon.cameras.project(recon.points[sel], i)
        np.testing.assert_allclose(np.abs(uv - np.floor(uv) - 0.5), 0.0, atol=REPROJECTION_TOL_PX)
    np.testing.assert_array_equal(recon.colors, colors.reshape(-1, 3))
    # The default filter of kind "vggt" keeps the upper half, as VGGT's demo does.
    assert len(filter_by_confidence(recon)) == pytest.approx(0.5 * len(recon), abs=S)


def test_vggt_point_map_mode_and_degenerate_cameras(rng):
    n, c2w, K_up, depth = _plane_scene(rng, S=2)
    S, H, W = depth.shape
    w2c = rigid_inverse(c2w)[:, :3]
    world = rng.normal(size=(S, H, W, 3))
    conf = np.full((S, H, W), 2.0)
    colors = np.zeros((S, H, W, 3), np.uint8)
    recon = vggt_to_reconstruction(
        w2c,
        K_up,
        depth,
        conf,
        colors,
        world_points=world,
        world_points_conf=conf + 1.0,
        use_point_map=True,
        source="vggt",
    )
    np.testing.assert_allclose(recon.points, world.reshape(-1, 3).astype(np.float32))
    assert "point head" in recon.source and recon.confidence.min() == 3.0
    # A zero field of view (the head's ReLU) gives an infinite focal length: rejected by name.
    bad = K_up.copy()
    bad[1, 0, 0] = np.inf
    with pytest.raises(ValueError, match=r"degenerate camera for frame\(s\) \[1\]"):
        vggt_to_reconstruction(w2c, bad, depth, conf, colors, source="vggt")
    with pytest.raises(ValueError, match="no valid point"):
        vggt_to_reconstruction(w2c, K_up, np.zeros_like(depth), conf, colors, source="vggt")


def test_dust3r_outputs_become_a_reconstruction_with_shifted_intrinsics(rng):
    n, c2w, K_up, depth = _plane_scene(rng, S=3)
    V, H, W = depth.shape
    # DUSt3R's PointCloudOptimizer: pts3d = pose @ unprojection of depth in its integer-centred grid.
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    pts = []
    for i in range(V):
        cam = np.stack([(u - K_up[i, 0, 2]) / K_up[i, 0, 0], (v - K_up[i, 1, 2]) / K_up[i, 1, 1], np.ones((H, W))], -1)
        cam *= depth[i][..., None]
        pts.append((cam @ c2w[i, :3, :3].T + c2w[i, :3, 3]).astype(np.float32))
    conf = (1.0 + np.exp(rng.normal(0.0, 1.0, (V, H, W)))).astype(np.float32)
    colors = rng.integers(0, 256, (V, H, W, 3), dtype=np.uint8)
    recon = dust3r_to_reconstruction(pts, list(conf), c2w.astype(np.float32), K_up, colors, n_frames=V, source="d")
    assert recon.confidence_kind == CONFIDENCE_KIND_DUST3R and len(recon) == V * H * W
    assert _on_plane_residual(recon.points, n).max() < FLOAT32_POINT_TOL
    for i in range(V):
        uv, _ = recon.cameras.project(recon.points[recon.frame_index == i], i)
        np.testing.assert_allclose(np.abs(uv - np.floor(uv) - 0.5), 0.0, atol=REPROJECTION_TOL_PX)
    # Default filter: DUSt3R's min_conf_thr 3.
    assert len(filter_by_confidence(recon)) == int((conf >= 3.0).sum())
    # Random or degenerate predictions can drive the alignment's focal length to 0 (log -> -inf):
    # named as such, not left to a generic "Cameras must be finite".
    K_bad = K_up.copy()
    K_bad[2, 0, 0] = K_bad[2, 1, 1] = np.nan
    with pytest.raises(ValueError, match=r"degenerate cameras for view\(s\) \[2\]"):
        dust3r_to_reconstruction(pts, conf, c2w, K_bad, colors, n_frames=V, source="d")
    # A single frame was fed as a duplicated pair: only the first copy is kept.
    one = dust3r_to_reconstruction(pts[:2], conf[:2], c2w[:2], K_up[:2], colors[:2], n_frames=1, source="d")
    assert len(one.cameras) == 1 and set(one.frame_index.tolist()) == {0} and len(one) == H * W


def test_dust3r_confidence_semantics(rng):
    V, H, W = 2, 4, 5
    pts = rng.normal(size=(V, H, W, 3))
    c2w = np.repeat(np.eye(4)[None], V, 0)
    K = np.repeat(np.array([[10.0, 0, 2.5], [0, 10.0, 2.0], [0, 0, 1]])[None], V, 0)
    colors = np.zeros((V, H, W, 3), np.uint8)
    log_conf = np.log(1.0 + np.exp(rng.normal(size=(V, H, W))))  # what scene.get_conf() returns
    with pytest.raises(ValueError, match=r"not DUSt3R's \(1 \+ exp\(x\) >= 1\).*im_conf"):
        dust3r_to_reconstruction(pts, log_conf, c2w, K, colors, n_frames=V, source="d")
    # An untrained head's confidence sits near 1 + exp(0) = 2, below DUSt3R's threshold of 3:
    # the interface's filter says so and suggests a threshold that keeps points.
    low = dust3r_to_reconstruction(pts, np.full((V, H, W), 2.0), c2w, K, colors, n_frames=V, source="random dust3r")
    with pytest.raises(ValueError, match=r"no point .* confidence >= 3 .*try threshold=2 or percentile=50"):
        filter_by_confidence(low)


def test_seva_normalised_intrinsics_are_the_pixel_pinhole(rng):
    fov = np.deg2rad(54.0)
    for W, H in ((576, 576), (1024, 576), (480, 640)):
        aspect = W / H
        # seva.geometry.get_default_intrinsics: the focal in units of the longer side.
        fx = 0.5 / np.tan(fov / 2) if aspect >= 1 else 0.5 / np.tan(fov / 2) / aspect
        fy = fx * aspect
        K_norm = np.array([[fx, 0, 0.5], [0, fy, 0.5], [0, 0, 1.0]])
        K = seva_intrinsics_to_pixels(K_norm, W, H)
        np.testing.assert_allclose(K, intrinsics_from_fov(54.0, W, H), atol=EXACT * W)
        np.testing.assert_allclose(pixels_to_seva_intrinsics(K, W, H), K_norm, atol=EXACT)


def test_cover_resize_and_crop_keeps_pixels_and_intrinsics_consistent(rng):
    h, w = 480, 640
    image = np.zeros((h, w, 3), np.uint8)
    K = intrinsics_from_fov(54.0, w, h)
    c2w = look_at_c2w(np.array([0.0, -3.0, 0.5]), np.zeros(3))
    cam = Cameras(K, c2w, w, h)
    world = np.array([[0.0, 0.0, 0.0], [0.3, 0.2, 0.1], [-0.2, 0.4, -0.1]])
    uv_old, _ = cam.project(world)
    for x, y in uv_old:
        image[int(y), int(x)] = 255
    out, K_new = cover_resize_and_crop(image, K, 576, 576)
    assert out.shape == (576, 576, 3)
    # Cover: 640x480 -> 768x576 (factor 1.2), then the centre 576 columns (96 cut on the left).
    np.testing.assert_allclose(K_new[0], [1.2 * K[0, 0], 0.0, 1.2 * K[0, 2] - 96.0])
    uv_new, _ = Cameras(K_new, c2w, 576, 576).project(world)
    np.testing.assert_allclose(uv_new, uv_old * 1.2 - [96.0, 0.0], atol=EXACT * 1e3)
    for x, y in uv_new:  # each marker is where the new intrinsics project its point
        window = out[int(y) - 3 : int(y) + 4, int(x) - 3 : int(x) + 4, 0].astype(float)
        iy, ix = np.unravel_index(window.argmax(), window.shape)
        assert abs(int(x) - 3 + ix + 0.5 - x) < MARKER_TOL_PX and abs(int(y) - 3 + iy + 0.5 - y) < MARKER_TOL_PX
    same, K_same = cover_resize_and_crop(out, K_new, 576, 576)  # already the working size
    np.testing.assert_array_equal(same, out)
    np.testing.assert_allclose(K_same, K_new)


def test_seva_conditioning_follows_demo_parse_task():
    K = intrinsics_from_fov(54.0, 576, 576)
    eyes = np.stack([np.linspace(-1, 1, 21), np.full(21, -3.0), np.zeros(21)], -1)
    cams = Cameras(np.repeat(K[None], 21, 0), look_at_c2w(eyes, np.zeros(3)), 576, 576)
    cond = seva_conditioning(cams, 20)
    assert cond["c2w"].shape == (21, 3, 4) and cond["c2w"].dtype == np.float32
    np.testing.assert_allclose(cond["c2w"], cams.c2w[:, :3].astype(np.float32))
    assert cond["input_indices"] == [0] and cond["anchor_indices"] == list(np.arange(1.0, 21.0))
    np.testing.assert_array_equal(cond["anchor_c2w"], cond["c2w"][1:])
    # Fewer targets than anchors (demo: linspace repeats targets); frame 0 is never an anchor.
    short = seva_conditioning(cams[np.arange(6)], 20)
    rounded = [round(i) for i in short["anchor_indices"]]
    assert min(rounded) == 1 and max(rounded) == 5 and len(rounded) == 20
    with pytest.raises(ValueError, match="at least 2 cameras"):
        seva_conditioning(cams[0], 20)


def test_png_frames_are_read_in_numeric_order(tmp_path, rng):
    from PIL import Image

    frames = rng.integers(0, 256, (4, 6, 5, 3), dtype=np.uint8)
    folder = tmp_path / "samples-rgb"
    folder.mkdir()
    for i, f in zip(range(998, 1002), frames):  # Seva's names: f"{i:03d}.png"
        Image.fromarray(f).save(folder / f"{i:03d}.png")
    np.testing.assert_array_equal(read_png_frames(folder, expected=4), frames)
    with pytest.raises(ValueError, match="expected 5 frames .* found 4"):
        read_png_frames(folder, expected=5)
    Image.fromarray(frames[0, :3]).save(folder / "1002.png")
    with pytest.raises(ValueError, match="different sizes"):
        read_png_frames(folder)
    with pytest.raises(ValueError, match="no numbered PNG"):
        read_png_frames(tmp_path / "missing")
    paths = write_png_frames(frames, tmp_path / "written")
    assert [p.rsplit("/", 1)[-1] for p in paths] == ["000.png", "001.png", "002.png", "003.png"]
    np.testing.assert_array_equal(read_png_frames(tmp_path / "written"), frames)


def test_seva_frames_become_a_video_with_the_exact_input():
    K = intrinsics_from_fov(54.0, 8, 8)
    cams = Cameras(np.repeat(K[None], 3, 0), np.repeat(np.eye(4)[None], 3, 0), 8, 8)
    frames = np.full((3, 8, 8, 3), 99, np.uint8)
    image = np.full((8, 8, 3), 100, np.uint8)  # Seva's round trip can darken it by one level
    video = seva_frames_to_video(frames, image, cams, "seva test")
    assert not video.synthetic and video.source == "seva test" and video.cameras is cams
    np.testing.assert_array_equal(video.frames[0], image)
    np.testing.assert_array_equal(video.frames[1:], frames[1:])


def test_relative_disparity_of_a_plane_up_to_scale_and_shift(rng):
    W, H = 48, 36
    K = intrinsics_from_fov(60.0, W, H)
    c2w = np.eye(4)
    n, d0 = np.array([0.3, -0.2, 1.0]), 2.0  # plane n.x = d0 in the camera frame
    _, dirs = Cameras(K, c2w, W, H).pixel_rays()
    z = d0 / (dirs @ n)
    true_points = dirs * z[..., None]
    a, b = 7.0, 0.4
    disparity = a / z + b  # affine-invariant: the model's scale and shift are unknown
    image = np.zeros((H, W, 3), np.uint8)
    recon = depth_anything_to_reconstruction(
        disparity, image, K, kind="relative", disparity_shift=-b, median_depth=1.0, source="da"
    )
    assert recon.confidence_kind == CONFIDENCE_KIND_NONE and len(recon) == W * H
    scale = 1.0 / np.median(z)
    np.testing.assert_allclose(recon.points, (true_points * scale).reshape(-1, 3), rtol=1e-5)
    # Without the shift the depths are no longer proportional to the truth (the cloud is
    # distorted, not just scaled): the shift is not a detail.
    bent = depth_anything_to_reconstruction(disparity, image, K, kind="relative", source="da")
    ratio = bent.points[:, 2] / z.reshape(-1)
    assert ratio.max() / ratio.min() > 1.01
    # Sky (disparity 0) is at infinity: dropped, and the median normalisation ignores it.
    sky = disparity.copy()
    sky[:5] = -b
    depth, valid = relative_disparity_to_depth(sky, shift=-b, median_depth=2.0)
    assert not valid[:5].any() and valid[5:].all() and np.median(depth[valid]) == pytest.approx(2.0)
    with pytest.raises(ValueError, match="disparity \\+ shift is <= 0"):
        relative_disparity_to_depth(np.zeros((4, 4)))


def test_metric_depth_and_the_choice_of_intrinsics():
    W, H = 40, 30
    depth = np.full((H, W), 3.0)
    depth[0, 0] = 0.0  # no prediction: dropped
    K = intrinsics_from_fov(70.0, W, H)
    recon = depth_anything_to_reconstruction(depth, np.zeros((H, W, 3), np.uint8), K, kind="metric", source="da")
    assert len(recon) == W * H - 1 and np.allclose(recon.points[:, 2], 3.0)
    np.testing.assert_allclose(
        recon.points, unproject_depth(depth[None], K[None], np.eye(4)[None])[0].reshape(-1, 3)[1:]
    )
    with pytest.raises(ValueError, match="kind must be"):
        depth_anything_to_reconstruction(depth, np.zeros((H, W, 3), np.uint8), K, kind="disparity", source="da")
    cams = Cameras(intrinsics_from_fov(40.0, W, H), np.eye(4), W, H)
    assert resolve_intrinsics(W, H, K=K)[1] == "given intrinsics"
    K_fov, how = resolve_intrinsics(W, H, fov_deg=70.0, video_cameras=cams)
    np.testing.assert_allclose(K_fov, K) and "FOV 70" in how
    np.testing.assert_allclose(resolve_intrinsics(W, H, video_cameras=cams)[0], cams.K[0])
    K_default, how = resolve_intrinsics(W, H)
    np.testing.assert_allclose(K_default, intrinsics_from_fov(54.0, W, H))
    assert "54 deg (Seva's default)" in how


def test_depth_anything_checkpoint_names(tmp_path, clean_env):
    assert parse_checkpoint_name("depth_anything_v2_vitl.pth") == {
        "kind": "relative",
        "encoder": "vitl",
        "max_depth": None,
    }
    assert parse_checkpoint_name("x/depth_anything_v2_metric_vkitti_vits.pth") == {
        "kind": "metric",
        "encoder": "vits",
        "max_depth": 80.0,
    }
    assert parse_checkpoint_name("depth_anything_v2_metric_hypersim_vitb.pth")["max_depth"] == 20.0
    assert parse_checkpoint_name("model.pth")["kind"] is None
    odd = tmp_path / "model.pth"
    odd.write_bytes(b"x")
    with pytest.raises(ValueError, match="relative or a metric"):
        adapters.DepthAnythingV2Reconstructor(odd)
    rec = adapters.DepthAnythingV2Reconstructor(odd, kind="metric", encoder="vitb", max_depth=10.0)
    assert (rec.kind, rec.encoder, rec.max_depth) == ("metric", "vitb", 10.0)
    named = tmp_path / "depth_anything_v2_metric_hypersim_vitl.pth"
    named.write_bytes(b"x")
    with pytest.raises(ValueError, match="is a metric checkpoint by its name, but kind='relative'"):
        adapters.DepthAnythingV2Reconstructor(named, kind="relative")
    metric = adapters.DepthAnythingV2Reconstructor(named)
    assert (metric.kind, metric.encoder, metric.max_depth) == ("metric", "vitl", 20.0)


def _weight_files(tmp_path):
    files = {}
    for name in (
        "modelv1.1.safetensors",
        "open_clip_pytorch_model.bin",
        "dust3r.pth",
        "model.pt",
        "depth_anything_v2_vitl.pth",
    ):
        (tmp_path / name).write_bytes(b"x")
        files[name] = tmp_path / name
    vae = tmp_path / "vae"
    vae.mkdir()
    (vae / "config.json").write_text("{}")
    (vae / "diffusion_pytorch_model.safetensors").write_bytes(b"x")
    files["vae"] = vae
    return files


def test_missing_weights_are_reported_before_torch_is_imported(tmp_path, clean_env):
    clean_env.setitem(sys.modules, "torch", None)  # any `import torch` would now fail
    files = _weight_files(tmp_path)
    cases = [
        (adapters.Dust3rReconstructor, {}, "VGER_DUST3R_WEIGHTS"),
        (adapters.VGGTReconstructor, {}, "VGER_VGGT_WEIGHTS"),
        (adapters.DepthAnythingV2Reconstructor, {}, "VGER_DEPTH_ANYTHING_WEIGHTS"),
        (
            adapters.SevaGenerator,
            {"vae": files["vae"], "clip": files["open_clip_pytorch_model.bin"]},
            "VGER_SEVA_WEIGHTS",
        ),
    ]
    for cls, extra, env in cases:
        with pytest.raises(adapters.MissingWeightsError, match=f"no path given.*{env}=PATH.*Get them"):
            cls(**extra)
        missing = tmp_path / "nowhere" / "w.pth"
        with pytest.raises(adapters.MissingWeightsError, match=f"{missing} \\(given\\) does not exist"):
            cls(missing, **extra)
        clean_env.setenv(env, str(missing))
        with pytest.raises(adapters.MissingWeightsError, match=f"\\(from \\${env}\\) does not exist"):
            cls(**extra)
        clean_env.delenv(env)
    # Seva's VAE folder must hold a diffusers AutoencoderKL; the CLIP encoder must be a file.
    (files["vae"] / "config.json").unlink()
    with pytest.raises(adapters.MissingWeightsError, match="has no config.json.*stable-diffusion-2-1-base"):
        adapters.SevaGenerator(files["modelv1.1.safetensors"], files["vae"], files["open_clip_pytorch_model.bin"])
    (files["vae"] / "config.json").write_text("{}")
    with pytest.raises(adapters.MissingWeightsError, match="is a folder, expected a file.*CLIP-ViT-H-14"):
        adapters.SevaGenerator(files["modelv1.1.safetensors"], files["vae"], tmp_path)
    # A DUSt3R folder is a Hugging Face checkpoint: config.json + model.safetensors.
    with pytest.raises(adapters.MissingWeightsError, match="has no model.safetensors or pytorch_model.bin"):
        adapters.Dust3rReconstructor(files["vae"])
    assert sys.modules["torch"] is None


def _built(files, **over):
    return {
        "dust3r": adapters.Dust3rReconstructor(files["dust3r.pth"], device="cpu"),
        "vggt": adapters.VGGTReconstructor(files["model.pt"], device="cpu"),
        "depth-anything": adapters.DepthAnythingV2Reconstructor(files["depth_anything_v2_vitl.pth"], device="cpu"),
        "seva": adapters.SevaGenerator(
            files["modelv1.1.safetensors"], files["vae"], files["open_clip_pytorch_model.bin"]
        ),
    }


def test_missing_packages_name_what_to_install(tmp_path, clean_env):
    files = _weight_files(tmp_path)
    built = _built(files)
    clean_env.setitem(sys.modules, "torch", None)
    for adapter in built.values():
        with pytest.raises(adapters.MissingPackageError, match="torch could not be imported.*pip install torch"):
            adapter.load()
    # torch present (a stand-in module), the upstream package absent.
    clean_env.setitem(sys.modules, "torch", types.ModuleType("torch"))
    for name in ("dust3r", "vggt", "seva", "depth_anything_v2"):
        clean_env.setitem(sys.modules, name, None)
    hints = {
        "dust3r": "dust3r.model could not be imported.*git clone --recursive https://github.com/naver/dust3r",
        "vggt": "vggt.models.vggt could not be imported.*github.com/facebookresearch/vggt",
        "depth-anything": "depth_anything_v2.dpt could not be imported.*github.com/DepthAnything/Depth-Anything-V2",
        "seva": "seva.eval could not be imported.*stable-virtual-camera.*NOT the unrelated PyPI package",
    }
    for name, adapter in built.items():
        with pytest.raises(adapters.MissingPackageError, match=hints[name]):
            adapter.load()
    # Loading switches the Hugging Face libraries to local files only.
    import os

    assert os.environ["HF_HUB_OFFLINE"] == "1" and os.environ["TRANSFORMERS_OFFLINE"] == "1"
    with pytest.raises(adapters.MissingPackageError, match="source folder .* does not exist"):
        adapters.Dust3rReconstructor(files["dust3r.pth"], repo=tmp_path / "no-clone").load()


def test_seva_checks_its_inputs_before_loading(tmp_path, clean_env):
    clean_env.setitem(sys.modules, "torch", None)
    files = _weight_files(tmp_path)
    gen = adapters.SevaGenerator(files["modelv1.1.safetensors"], files["vae"], files["open_clip_pytorch_model.bin"])
    K = intrinsics_from_fov(54.0, 64, 48)
    traj = Cameras(np.repeat(K[None], 3, 0), np.repeat(np.eye(4)[None], 3, 0), 64, 48)
    with pytest.raises(ValueError, match="32x48 but the trajectory's cameras are 64x48"):
        gen.generate(np.zeros((48, 32, 3), np.uint8), traj)
    with pytest.raises(ValueError, match="at least 2 cameras"):
        gen.generate(np.zeros((48, 64, 3), np.uint8), traj[0])
    with pytest.raises(ValueError, match="multiples of 64"):
        adapters.SevaGenerator(
            files["modelv1.1.safetensors"], files["vae"], files["open_clip_pytorch_model.bin"], image_size=(500, 576)
        )
    # A folder holding modelv1.1.safetensors is accepted as the weights, as seva.utils.load_model does.
    assert adapters.SevaGenerator(tmp_path, files["vae"], files["open_clip_pytorch_model.bin"]).weights_dir == tmp_path


def test_images_are_converted_and_resized_with_a_warning(rng):
    rgb = rng.integers(0, 256, (20, 30, 3), dtype=np.uint8)
    with pytest.warns(UserWarning, match="grayscale"):
        gray = to_rgb_uint8(rgb[..., 0], "T")
    np.testing.assert_array_equal(gray, np.repeat(rgb[..., :1], 3, -1))
    with pytest.warns(UserWarning, match="grayscale"):
        assert to_rgb_uint8(rgb[..., :1], "T").shape == (20, 30, 3)
    rgba = np.concatenate([rgb, np.zeros((20, 30, 1), np.uint8)], -1)
    rgba[:10, :, 3] = 255
    with pytest.warns(UserWarning, match="RGBA"):
        out = to_rgb_uint8(rgba, "T")
    np.testing.assert_array_equal(out[:10], rgb[:10])  # opaque: unchanged
    assert (out[10:] == 255).all()  # transparent: white, as Seva's and VGGT's loaders do
    with pytest.warns(UserWarning, match="float"):
        np.testing.assert_array_equal(to_rgb_uint8(rgb / 255.0, "T"), rgb)
    with pytest.raises(ValueError, match="must lie in \\[0, 1\\]"):
        to_rgb_uint8(rgb * 2.0, "T")
    with pytest.raises(ValueError, match="expected an \\(H, W, 3\\)"):
        to_rgb_uint8(np.zeros((4, 4, 2), np.uint8), "T")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert to_rgb_uint8(rgb, "T") is not None  # RGB uint8 passes silently
    with pytest.warns(UserWarning, match="resized a 30x20 px image to 15x10 px"):
        small, factors = fit_side_limits(rgb, "T", max_side=15)
    assert small.shape == (10, 15, 3) and factors == (0.5, 0.5)
    with pytest.warns(UserWarning, match="shorter side at least 40"):
        big, factors = fit_side_limits(rgb, "T", min_side=40)
    assert big.shape == (40, 60, 3) and factors == (2.0, 2.0)
    with pytest.raises(ValueError, match="aspect ratio 5.0:1"):
        fit_side_limits(np.zeros((10, 50, 3), np.uint8), "T")
    tiny = rng.integers(0, 256, (3, 12, 16, 3), dtype=np.uint8)
    with pytest.warns(UserWarning, match="resized a 16x12 px image to 43x32 px"):
        frames, _ = prepare_frames(tiny, "T")
    assert frames.shape == (3, 32, 43, 3)


def test_factories_build_the_real_backends_by_name(tmp_path, clean_env):
    files = _weight_files(tmp_path)
    with pytest.raises(ValueError, match="unknown reconstructor 'nope'; real backends: depth-anything, dust3r, vggt"):
        adapters.make_reconstructor("nope")
    with pytest.raises(ValueError, match="unknown video generator 'rendered'; real backends: seva .*RenderedVideo"):
        adapters.make_video_generator("rendered")
    vggt = adapters.make_reconstructor("vggt", weights=str(files["model.pt"]), device="cpu", dtype="float32")
    assert isinstance(vggt, adapters.VGGTReconstructor) and isinstance(vggt, Reconstructor)
    clean_env.setenv("VGER_DUST3R_WEIGHTS", str(files["dust3r.pth"]))
    dust3r = adapters.make_reconstructor("dust3r", device="cpu", niter=10)
    assert isinstance(dust3r, Reconstructor) and dust3r.niter == 10 and dust3r.weights == files["dust3r.pth"]
    da = adapters.make_reconstructor("depth-anything", weights=str(files["depth_anything_v2_vitl.pth"]), fov_deg=60.0)
    assert isinstance(da, Reconstructor) and da.kind == "relative"
    seva = adapters.make_video_generator(
        "seva",
        weights=str(files["modelv1.1.safetensors"]),
        vae=str(files["vae"]),
        clip=str(files["open_clip_pytorch_model.bin"]),
        num_steps=4,
    )
    assert isinstance(seva, VideoGenerator) and seva.num_steps == 4
    with pytest.raises(TypeError):
        adapters.make_reconstructor("vggt", weights=str(files["model.pt"]), niter=3)  # a DUSt3R option
    assert set(adapters.RECONSTRUCTORS) == {"dust3r", "vggt", "depth-anything"}
    assert isinstance(Video(np.zeros((1, 2, 2, 3), np.uint8), None, False, "x"), Video)


def test_depth_anything_reconstruct_keeps_the_field_of_view_when_it_resizes(tmp_path, clean_env, rng):
    # The model call is replaced by a known metric prediction: a wall 3 m in front of the camera.
    weights = tmp_path / "depth_anything_v2_metric_hypersim_vits.pth"
    weights.write_bytes(b"x")
    rec = adapters.DepthAnythingV2Reconstructor(weights, device="cpu")
    seen = []

    def predict(image):
        seen.append(image.shape)
        return np.full(image.shape[:2], 3.0)

    clean_env.setattr(rec, "predict", predict)
    W, H = 1100, 800  # above the 1024 px the adapter gives the model
    K = intrinsics_from_fov(60.0, W, H)
    frames = rng.integers(0, 256, (2, H, W, 3), dtype=np.uint8)
    cams = Cameras(np.repeat(K[None], 2, 0), np.repeat(np.eye(4)[None], 2, 0), W, H)
    with pytest.warns(UserWarning, match="resized a 1100x800 px image to 1024x745 px"):
        recon = rec.reconstruct(Video(frames, cams, False, "photos"))
    assert seen == [(745, 1024, 3)] and len(recon) == 745 * 1024 and recon.confidence_kind == CONFIDENCE_KIND_NONE
    assert "the video's camera of frame 0" in recon.source and "metric" in recon.source
    # The wall spans the same field of view: |x| up to 3 tan(30 deg) less half a pixel.
    half_width = 3.0 * np.tan(np.deg2rad(30.0))
    assert np.abs(recon.points[:, 0]).max() == pytest.approx(half_width * (1 - 1 / 1024), rel=1e-3)
    np.testing.assert_allclose(recon.points[:, 2], 3.0)


# ------------------------------------------------------------ Depth Anything V2 via transformers


def _hub_folder(tmp_path, name="da_hub", **config):
    """A hub-format folder as huggingface-cli writes it (config.json + model.safetensors);
    the weights file is a stand-in, never read by these tests."""
    import json

    folder = tmp_path / name
    folder.mkdir()
    body = {
        "model_type": "depth_anything",
        "patch_size": 14,
        "backbone_config": {"model_type": "dinov2", "hidden_size": 384},
    }
    body.update(config)
    (folder / "config.json").write_text(json.dumps(body))
    (folder / "model.safetensors").write_bytes(b"x")
    return folder


def test_hub_input_shape_follows_transformers_dpt_resize():
    """transformers' get_resize_output_image_size with keep_aspect_ratio: the scale (to 518 on
    that side) closer to 1 wins, then each side rounds to a multiple of 14. E.g. 640x480:
    518/480 = 1.079 beats 518/640 = 0.809, so height 518 and width 640 * 1.079 = 690.7 -> 686."""
    assert hub_input_shape(480, 640) == (518, 686)
    assert hub_input_shape(300, 200) == (518, 350)  # 1.727 (height) beats 2.59 (width)
    assert hub_input_shape(60, 80) == (392, 518)  # 6.475 (width) beats 8.633 (height)
    assert hub_input_shape(518, 518) == (518, 518)
    assert hub_input_shape(1024, 768) == (686, 518)  # 0.674 (width) beats 0.506 (height): 1024 * 0.674 -> 686
    assert hub_input_shape(480, 640, keep_aspect_ratio=False) == (518, 518)
    for h, w in [(37, 150), (517, 1033), (999, 1000)]:
        out = hub_input_shape(h, w)
        assert out[0] % 14 == 0 and out[1] % 14 == 0 and abs(out[1] / out[0] - w / h) < 14 / min(out) * w / h + 1e-9
    with pytest.raises(ValueError, match="less than one 14 px patch"):
        hub_input_shape(40, 4000)


def test_hub_preprocess_resizes_rescales_and_normalises_rgb():
    image = np.zeros((30, 40, 3), np.uint8)
    image[..., 0] = 255  # pure red: channel 0 of the tensor (RGB, not upstream's BGR)
    image[..., 2] = 51
    x = hub_preprocess(image)
    assert x.shape == (1, 3) + hub_input_shape(30, 40) and x.dtype == np.float32
    mean, std = np.asarray(HUB_PREPROCESSING["image_mean"]), np.asarray(HUB_PREPROCESSING["image_std"])
    expected = (np.array([255.0, 0.0, 51.0]) / 255.0 - mean) / std  # a constant stays constant under resampling
    np.testing.assert_allclose(x[0].reshape(3, -1), np.repeat(expected[:, None], x[0, 0].size, 1), atol=1e-6)
    # A bright left half stays on the left after the resize.
    split = np.zeros((30, 40, 3), np.uint8)
    split[:, :20] = 200
    y = hub_preprocess(split)[0, 1]
    assert y[:, : y.shape[1] // 2 - 8].min() > y[:, y.shape[1] // 2 + 8 :].max()
    with pytest.raises(ValueError, match="uint8 RGB"):
        hub_preprocess(image.astype(np.float32))


def _torch_bicubic_1d(values, n_out, a=-0.75):
    """Scalar reference of torch's 1-D bicubic (align_corners=False): x = (i + 0.5) n / n_out
    - 0.5, Keys kernel on the 4 nearest taps, taps clamped to the edge."""
    n = len(values)
    out = []
    for i in range(n_out):
        x = (i + 0.5) * n / n_out - 0.5
        x0 = int(np.floor(x))
        total = 0.0
        for k in range(-1, 3):
            d = abs(x - (x0 + k))
            w = ((a + 2) * d - (a + 3)) * d * d + 1 if d <= 1 else ((a * d - 5 * a) * d + 8 * a) * d - 4 * a
            total += w * values[min(max(x0 + k, 0), n - 1)]
        out.append(total)
    return np.array(out)


def test_resize_prediction_is_torch_bicubic(rng):
    small = rng.normal(size=(7, 9))
    for H, W in [(20, 31), (5, 4), (7, 9)]:
        got = resize_prediction(small, H, W)
        ref = np.array([_torch_bicubic_1d(row, W) for row in small])
        ref = np.array([_torch_bicubic_1d(col, H) for col in ref.T]).T
        np.testing.assert_allclose(got, ref, atol=EXACT)
    np.testing.assert_allclose(resize_prediction(small, 7, 9), small, atol=EXACT)  # same size: unchanged
    np.testing.assert_allclose(resize_prediction(np.full((37, 49), 2.5), 60, 80), 2.5, atol=EXACT)
    with pytest.raises(ValueError, match=r"\(h, w\)"):
        resize_prediction(small[None], 4, 4)


def test_hub_prediction_of_a_plane_back_to_the_frame(rng):
    """A relative model's disparity of a plane at the model's working size (392 x 518 for a
    60 x 80 frame), resized back and unprojected, lands on the plane up to scale: disparity
    is affine in the pixel coordinates for a plane, which bicubic resampling nearly keeps."""
    H, W = 60, 80
    h, w = hub_input_shape(H, W)
    K = intrinsics_from_fov(60.0, W, H)
    n, offset = np.array([0.1, -0.2, 1.0]), 2.0  # plane n.x = offset, in the camera frame
    # Inverse depth at pixel (u, v) (interface convention, centres at +0.5): n.K^-1 (u, v, 1) / offset.
    coef = np.linalg.inv(K).T @ n / offset
    u_model = (np.arange(w) + 0.5) * W / w  # the model pixels' centres in frame pixels
    v_model = (np.arange(h) + 0.5) * H / h
    disparity = coef[0] * u_model[None, :] + coef[1] * v_model[:, None] + coef[2]
    prediction = resize_prediction(3.7 * disparity, H, W)  # unknown scale
    recon = depth_anything_to_reconstruction(
        prediction, np.zeros((H, W, 3), np.uint8), K, kind="relative", source="hub"
    )
    points = recon.points.astype(np.float64)
    scale = offset / np.median(points @ n)  # the relative depth's unknown scale
    np.testing.assert_allclose((points * scale) @ n, offset, rtol=BICUBIC_PLANE_RTOL)
    # Metric: the same map taken as metres is used as is (sigmoid x max_depth head).
    metric = depth_anything_to_reconstruction(
        np.full((H, W), 4.0), np.zeros((H, W, 3), np.uint8), K, kind="metric", source="hub"
    )
    np.testing.assert_allclose(metric.points[:, 2], 4.0, atol=FLOAT32_POINT_TOL)


def test_hub_config_gives_kind_and_max_depth(tmp_path):
    relative = read_hub_config(_hub_folder(tmp_path, "rel"))
    assert relative == {"kind": "relative", "max_depth": None, "encoder": "vits", "patch_size": 14}
    metric = read_hub_config(
        _hub_folder(
            tmp_path, "met", depth_estimation_type="metric", max_depth=20, backbone_config={"hidden_size": 1024}
        )
    )
    assert (metric["kind"], metric["max_depth"], metric["encoder"]) == ("metric", 20.0, "vitl")
    with pytest.raises(ValueError, match="config.json: model_type is 'dpt'"):
        read_hub_config(_hub_folder(tmp_path, "dpt", model_type="dpt"))
    with pytest.raises(ValueError, match="a metric model needs max_depth"):
        read_hub_config(_hub_folder(tmp_path, "nomax", depth_estimation_type="metric", max_depth=None))
    with pytest.raises(ValueError, match="depth_estimation_type is 'disparity'"):
        read_hub_config(_hub_folder(tmp_path, "odd", depth_estimation_type="disparity"))
    # Preprocessing: the folder's preprocessor_config.json, else the DA-V2 defaults.
    folder = _hub_folder(tmp_path, "pre")
    settings, origin = read_hub_preprocessing(folder)
    assert settings == HUB_PREPROCESSING and "defaults" in origin
    (folder / "preprocessor_config.json").write_text(
        '{"size": {"height": 364, "width": 364}, "image_mean": [0.5, 0.5, 0.5], "image_std": [0.5, 0.5, 0.5]}'
    )
    settings, origin = read_hub_preprocessing(folder)
    assert (
        settings["size"] == (364, 364)
        and settings["image_mean"] == (0.5, 0.5, 0.5)
        and origin == "preprocessor_config.json"
    )
    (folder / "preprocessor_config.json").write_text('{"do_pad": true}')
    with pytest.raises(ValueError, match="do_pad=True is not supported"):
        read_hub_preprocessing(folder)


def test_hub_folder_selects_the_transformers_path_without_importing_it(tmp_path, clean_env):
    clean_env.setitem(sys.modules, "torch", None)
    clean_env.setitem(sys.modules, "transformers", None)
    rec = adapters.DepthAnythingV2Reconstructor(
        _hub_folder(tmp_path, "m", depth_estimation_type="metric", max_depth=80), device="cpu"
    )
    assert (rec.backend, rec.kind, rec.max_depth, rec.encoder) == ("transformers", "metric", 80.0, "vits")
    assert adapters.DepthAnythingV2Reconstructor(_hub_folder(tmp_path, "r")).kind == "relative"
    with pytest.raises(ValueError, match="is a metric model .*but kind='relative'"):
        adapters.DepthAnythingV2Reconstructor(tmp_path / "m", kind="relative")
    with pytest.raises(ValueError, match="has max_depth 80 .*but max_depth=20"):
        adapters.DepthAnythingV2Reconstructor(tmp_path / "m", max_depth=20)
    with pytest.raises(ValueError, match="has a vits backbone, but encoder='vitl'"):
        adapters.DepthAnythingV2Reconstructor(tmp_path / "m", encoder="vitl")
    (tmp_path / "r" / "model.safetensors").unlink()
    with pytest.raises(adapters.MissingWeightsError, match="has no model.safetensors or model.safetensors.index.json"):
        adapters.DepthAnythingV2Reconstructor(tmp_path / "r")
    with pytest.raises(adapters.MissingPackageError, match="torch could not be imported"):
        rec.load()
    clean_env.setitem(sys.modules, "torch", types.ModuleType("torch"))
    with pytest.raises(
        adapters.MissingPackageError, match=r"transformers could not be imported.*vger_jax\[depth-anything\]"
    ):
        rec.load()
    import os

    assert os.environ["HF_HUB_OFFLINE"] == "1" and os.environ["TRANSFORMERS_OFFLINE"] == "1"
