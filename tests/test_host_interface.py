"""The host-side interface: validated values, frame subsampling, confidence filtering."""

import numpy as np
import pytest

from vger_jax.host import (
    CONFIDENCE_KIND_DUST3R,
    CONFIDENCE_KIND_NONE,
    CONFIDENCE_KIND_VGGT,
    Cameras,
    Reconstruction,
    Video,
    filter_by_confidence,
    look_at_camera,
    subsample_frames,
    uniform_frame_indices,
)


def _cameras(n=3, w=8, h=6):
    cam = look_at_camera((0.0, -2.0, 1.0), (0.0, 0.0, 0.0), w, h)
    return Cameras(np.repeat(cam.K, n, 0), np.repeat(cam.c2w, n, 0), w, h)


def _recon(conf, kind=CONFIDENCE_KIND_DUST3R, points=None):
    conf = np.asarray(conf, np.float32)
    points = np.arange(3 * len(conf), dtype=np.float32).reshape(-1, 3) if points is None else points
    return Reconstruction(
        points=points,
        colors=None,
        confidence=conf,
        confidence_kind=kind,
        frame_index=np.zeros(len(conf), np.int32),
        cameras=None,
        synthetic=True,
        source="test",
    )


def test_cameras_validate_shapes_and_rotations():
    cam = _cameras(1)
    with pytest.raises(ValueError, match=r"\(N, 3, 3\)"):
        Cameras(np.eye(2)[None], cam.c2w, 8, 6)
    with pytest.raises(ValueError, match="proper rotation"):
        Cameras(cam.K, cam.c2w * np.diag([2.0, 1.0, 1.0, 1.0]), 8, 6)
    mirrored = cam.c2w.copy()
    mirrored[0, :3, 0] *= -1
    with pytest.raises(ValueError, match="proper rotation"):
        Cameras(cam.K, mirrored, 8, 6)
    with pytest.raises(ValueError, match="positive integers"):
        Cameras(cam.K, cam.c2w, 0, 6)
    with pytest.raises(ValueError, match="at least one"):
        Cameras(np.zeros((0, 3, 3)), np.zeros((0, 4, 4)), 8, 6)
    with pytest.raises(ValueError):
        cam.K[0, 0, 0] = 1.0  # read-only: a frozen value cannot change behind the caller


def test_cameras_w2c_and_rays_round_trip():
    cam = _cameras(1, 16, 12)
    np.testing.assert_allclose(cam.w2c[0] @ cam.c2w[0], np.eye(4), atol=1e-12)
    origins, dirs = cam.pixel_rays(0)
    depth = 1.7
    points = (origins + depth * dirs).reshape(-1, 3)
    uv, z = cam.project(points)
    u, v = np.meshgrid(np.arange(16) + 0.5, np.arange(12) + 0.5)
    np.testing.assert_allclose(z, depth, atol=1e-12)
    np.testing.assert_allclose(uv, np.stack([u.ravel(), v.ravel()], 1), atol=1e-9)


def test_video_validation():
    cams = _cameras(2)
    frames = np.zeros((2, 6, 8, 3), np.uint8)
    v = Video(frames, cams, synthetic=True, source="test")
    assert len(v) == 2 and (v.width, v.height) == (8, 6)
    np.testing.assert_array_equal(v.frame_numbers, [0, 1])
    with pytest.raises(ValueError, match="uint8"):
        Video(frames.astype(np.float32), cams, True, "x")
    with pytest.raises(ValueError, match="2 frames but 3 cameras"):
        Video(frames, _cameras(3), True, "x")
    with pytest.raises(ValueError, match="are 8x6 but cameras are 9x6"):
        Video(frames, _cameras(2, w=9), True, "x")
    with pytest.raises(ValueError, match="at least one frame"):
        Video(np.zeros((0, 6, 8, 3), np.uint8), None, True, "x")


def test_subsample_frames_uniform_keeps_input_frame():
    n = 21
    video = Video(
        np.arange(n, dtype=np.uint8)[:, None, None, None] * np.ones((1, 6, 8, 3), np.uint8),
        _cameras(n),
        synthetic=True,
        source="test",
    )
    for k in (1, 3, 5, 7, 10, 15, 21):
        idx = uniform_frame_indices(n, k)
        assert idx[0] == 0 and len(np.unique(idx)) == k and np.all(np.diff(idx) > 0)
        if k > 1:
            assert idx[-1] == n - 1
            gaps = np.diff(idx)
            assert gaps.max() - gaps.min() <= 1  # uniform up to rounding
    sub = subsample_frames(video, 10)
    np.testing.assert_array_equal(sub.frame_numbers, uniform_frame_indices(n, 10))
    np.testing.assert_array_equal(sub.frames[:, 0, 0, 0], sub.frame_numbers)
    np.testing.assert_array_equal(sub.cameras.c2w, video.cameras.c2w[sub.frame_numbers])
    np.testing.assert_array_equal(subsample_frames(sub, 3).frame_numbers, sub.frame_numbers[[0, 5, 9]])  # 4.5 rounds up


def test_subsample_frames_bad_k():
    video = Video(np.zeros((4, 6, 8, 3), np.uint8), None, synthetic=False, source="test")
    with pytest.raises(ValueError, match="K = 5 frames from a video of 4"):
        subsample_frames(video, 5)
    with pytest.raises(ValueError, match="K >= 1"):
        subsample_frames(video, 0)


def test_filter_by_confidence_threshold_percentile_and_default():
    r = _recon([1.0, 2.0, 3.5, 5.0])
    assert len(filter_by_confidence(r, threshold=3.0)) == 2
    assert len(filter_by_confidence(r, percentile=50)) == 2
    assert len(filter_by_confidence(r)) == 2  # DUSt3R's default: conf > 3
    vggt = _recon([1.0, 2.0, 3.0, 4.0], kind=CONFIDENCE_KIND_VGGT)
    assert len(filter_by_confidence(vggt)) == 2  # VGGT's demo: above the 50th percentile
    with pytest.raises(ValueError, match="not both"):
        filter_by_confidence(r, threshold=1.0, percentile=5)
    with pytest.raises(ValueError, match="no default"):
        filter_by_confidence(_recon([1.0], kind="mystery"))


def test_filter_by_confidence_drops_nonfinite_and_explains_empty():
    points = np.array([[0, 0, 0], [np.nan, 0, 0], [1, 1, 1]], np.float32)
    r = Reconstruction(
        points=points,
        colors=None,
        confidence=None,
        confidence_kind=CONFIDENCE_KIND_NONE,
        frame_index=np.zeros(3, np.int32),
        cameras=None,
        synthetic=True,
        source="test",
    )
    assert len(filter_by_confidence(r)) == 2
    with pytest.raises(ValueError, match=r"try threshold=.*percentile=50"):
        filter_by_confidence(_recon([1.0, 2.0]), threshold=10.0)


def test_reconstruction_validation_and_point_cloud():
    with pytest.raises(ValueError, match="confidence is None"):
        Reconstruction(np.zeros((2, 3)), None, None, CONFIDENCE_KIND_DUST3R, np.zeros(2, np.int32), None, True, "x")
    with pytest.raises(ValueError, match="refers to frame 3"):
        Reconstruction(np.zeros((2, 3)), None, None, CONFIDENCE_KIND_NONE, np.array([0, 3]), _cameras(2), True, "x")
    colors = np.full((4, 3), 7, np.uint8)
    r = Reconstruction(
        np.ones((4, 3)), colors, np.arange(4.0), CONFIDENCE_KIND_DUST3R, np.zeros(4, np.int32), None, True, "src"
    )
    cloud = r.to_point_cloud()
    np.testing.assert_array_equal(cloud.points, r.points)
    np.testing.assert_array_equal(cloud.colors, colors)
    np.testing.assert_array_equal(cloud.confidence, r.confidence)
    assert cloud.source == "src"
