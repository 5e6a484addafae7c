"""The offline (synthetic) backends: rendered video, depth fusion, the monocular baseline."""

import numpy as np
import pytest

from vger_jax.host import (
    DepthFusion,
    Reconstructor,
    RenderedVideo,
    SingleViewDepth,
    Video,
    VideoGenerator,
    filter_by_confidence,
    look_at_camera,
    subsample_frames,
)
from vger_jax.metrics.reconstruction import nearest_distances
from vger_jax.scenes import get_scene, render_views, scene_renderer

W, H = 64, 48
ON_SURFACE = 1e-3  # metres: exact depth in float32 plus tessellation


def _video(name, n_frames=9):
    scene = get_scene(name)
    image = render_views(scene, scene.input_camera(W, H)).rgb[0]
    return scene, RenderedVideo(scene).generate(image, scene.video_cameras(n_frames, W, H))


def test_backends_implement_the_protocols():
    scene = get_scene("table")
    assert isinstance(RenderedVideo(scene), VideoGenerator)
    assert isinstance(DepthFusion(scene), Reconstructor)
    assert isinstance(SingleViewDepth(scene), Reconstructor)


def test_rendered_video_is_labelled_and_starts_with_the_input():
    scene, video = _video("bench")
    assert len(video) == 9 and video.synthetic and "synthetic" in video.source
    np.testing.assert_array_equal(video.frames[0], render_views(scene, scene.input_camera(W, H)).rgb[0])
    assert not np.array_equal(video.frames[0], video.frames[4])  # the camera moved
    with pytest.raises(ValueError, match="32x48 but the trajectory's cameras are 64x48"):
        RenderedVideo(scene).generate(np.zeros((48, 32, 3), np.uint8), scene.video_cameras(3, W, H))


def test_fused_points_lie_on_the_true_surface():
    scene, video = _video("table")
    recon = DepthFusion(scene).reconstruct(subsample_frames(video, 5))
    assert recon.synthetic and "synthetic" in recon.source
    assert np.abs(scene.signed_distance(recon.points)).max() < ON_SURFACE
    assert recon.confidence.min() >= 0 and recon.confidence.max() <= 1
    assert set(np.unique(recon.frame_index)) == set(range(5))
    kept = filter_by_confidence(recon)
    assert 0.5 * len(recon) < len(kept) < len(recon)  # grazing and edge pixels dropped


def test_fusion_noise_is_seeded_and_sized():
    scene, video = _video("stone", 3)
    sigma = 0.004
    a = DepthFusion(scene, depth_noise_std=sigma, seed=1).reconstruct(video)
    b = DepthFusion(scene, depth_noise_std=sigma, seed=1).reconstruct(video)
    np.testing.assert_array_equal(a.points, b.points)
    off = np.abs(scene.signed_distance(a.points))
    # Noise along the optical axis moves points off the surface by at most |noise| (less on
    # oblique surfaces), so the spread is of the order of sigma.
    assert 0.3 * sigma < np.median(off) < 1.5 * sigma


def test_single_view_exact_sees_only_visible_surfaces():
    scene, video = _video("cabinet")
    recon = SingleViewDepth.exact(scene).reconstruct(video)
    assert np.abs(scene.signed_distance(recon.points)).max() < ON_SURFACE
    eye = video.cameras.centers[0]
    assert scene_renderer(scene).visible_from(recon.points, eye).all()
    # Nothing behind objects: the occluded part of the true surface stays empty.
    reference = scene.reference_points(4000)
    hidden = ~scene_renderer(scene).visible_from(reference, eye)
    assert hidden.mean() > 0.2  # the cabinet's back and the floor behind it
    covered = nearest_distances(reference[hidden], recon.points) < 0.02
    assert covered.mean() < 0.1


def test_single_view_smearing_puts_points_in_free_space():
    scene, video = _video("table")
    recon = SingleViewDepth(scene, blur_sigma=0.02).reconstruct(video)
    cam = video.cameras[0]
    # Each point lies on its own pixel's ray: project it back to find the pixel, and compare
    # its depth with the exact depth that pixel sees.
    uv, est_depth = cam.project(recon.points)
    col, row = np.floor(uv).astype(int).T
    true_depth = render_views(scene, cam).depth[0][row, col]
    pulled_forward = est_depth < true_depth - 0.01
    assert pulled_forward.mean() > 0.05  # the frustum tails in front of the background
    # A point on a ray before the first surface it meets is in free space, by definition.
    assert np.all(scene.signed_distance(recon.points[pulled_forward]) > 0.0)
    assert (scene.signed_distance(recon.points) > 0.01).mean() > 0.05
    assert recon.confidence_kind == "none" and recon.synthetic
    np.testing.assert_array_equal(recon.points, SingleViewDepth(scene, blur_sigma=0.02).reconstruct(video).points)


def test_empty_depth_and_missing_cameras_are_clear_errors():
    scene = get_scene("garden")
    sky = look_at_camera((0.0, -2.0, 1.0), (0.0, -6.0, 3.0), W, H)
    image = np.zeros((H, W, 3), np.uint8)
    video = RenderedVideo(scene).generate(image, sky)
    with pytest.raises(ValueError, match="sees nothing of scene 'garden'"):
        SingleViewDepth(scene).reconstruct(video)
    with pytest.raises(ValueError, match="see.* nothing of scene 'garden'"):
        DepthFusion(scene).reconstruct(video)
    no_cams = Video(video.frames, None, synthetic=True, source="x")
    with pytest.raises(ValueError, match="has no cameras"):
        DepthFusion(scene).reconstruct(no_cams)
