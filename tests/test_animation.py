"""Motion writers: GIF and MP4 read back with the frame count and size that were written;
rollouts growing over time and the arm's spheres coloured by clearance, drawn from arrays."""

import numpy as np
import pytest

from vger_jax.viz.animation import (
    arm_frames,
    frame_indices,
    read_animation,
    rollout_frames,
    save_arm_animation,
    save_rollout_animation,
    save_video_animation,
    write_animation,
)

# MP4 is lossy (H.264, 4:2:0 chroma): mean absolute error per channel on smooth frames.
MP4_MEAN_ABS_TOLERANCE = 12.0


def moving_square(n=9, h=40, w=54):
    """Distinct frames: a white square moving across a gradient."""
    frames = np.zeros((n, h, w, 3), np.uint8)
    frames[..., 0] = np.linspace(0, 200, w, dtype=np.uint8)[None, None, :]
    for i in range(n):
        x = 2 + i * 4
        frames[i, 10:22, x : x + 12] = 255
    return frames


@pytest.mark.parametrize("suffix", [".gif", ".mp4"])
def test_written_animation_reads_back_with_its_frame_count_and_size(tmp_path, suffix):
    frames = moving_square()
    path = write_animation(tmp_path / f"video{suffix}", frames, fps=8)
    back = read_animation(path)
    assert back.shape == frames.shape
    assert not list(tmp_path.glob(".*tmp*"))  # the temporary file was renamed into place
    if suffix == ".gif":
        assert np.array_equal(back, frames)  # fewer than 256 colours: exact
    else:
        assert np.abs(back.astype(float) - frames).mean() < MP4_MEAN_ABS_TOLERANCE


def test_odd_sizes_are_padded_for_mp4_and_a_video_value_is_accepted(tmp_path):
    from vger_jax.host.interface import Video

    frames = moving_square(5, 33, 47)
    video = Video(frames=frames, cameras=None, synthetic=True, source="test")
    back = read_animation(save_video_animation(tmp_path / "v.mp4", video, fps=5))
    assert back.shape == (5, 34, 48, 3)
    assert read_animation(save_video_animation(tmp_path / "v.gif", video)).shape == (5, 33, 47, 3)


def test_bad_arguments_are_refused(tmp_path):
    with pytest.raises(ValueError, match="written as .gif or .mp4"):
        write_animation(tmp_path / "v.avi", moving_square())
    with pytest.raises(ValueError, match=r"\(N, H, W, 3\)"):
        write_animation(tmp_path / "v.gif", np.zeros((0, 4, 4, 3), np.uint8))
    with pytest.raises(ValueError, match="fps"):
        write_animation(tmp_path / "v.gif", moving_square(), fps=0)
    assert not (tmp_path / "v.gif").exists()


def test_frame_indices_cover_the_horizon_without_repeats():
    assert frame_indices(101, 5).tolist() == [0, 25, 50, 75, 100]
    assert frame_indices(3, 10).tolist() == [0, 1, 2]


def test_rollout_frames_grow_over_time(tmp_path):
    t = np.linspace(0, 1, 31)
    traj = np.stack([np.stack([t, np.sin(3 * t + k), 0.2 * k + 0 * t], -1) for k in range(3)])  # (3, 31, 3)
    frames = rollout_frames(
        traj,
        goal=traj[0, -1],
        success=[True, False, True],
        points=np.zeros((10, 3)),
        n_frames=6,
        size=(160, 120),
        dt=0.1,
        title="test",
    )
    assert frames.shape == (6, 120, 160, 3) and frames.dtype == np.uint8
    # Later frames draw more of each path: more non-background pixels.
    ink = [(f.astype(int).sum(-1) < 600).sum() for f in frames]
    assert ink[-1] > ink[0]
    path = save_rollout_animation(tmp_path / "rollout.gif", traj, n_frames=6, size=(160, 120), fps=6)
    assert read_animation(path).shape == (6, 120, 160, 3)
    with pytest.raises(ValueError, match="one value per trajectory"):
        rollout_frames(traj, success=[True])


def test_arm_frames_colour_spheres_by_clearance(tmp_path):
    n_t, n_s = 12, 4
    s = np.linspace(0, 1, n_t)[:, None]
    centres = np.stack(
        [0.1 * np.arange(n_s)[None].repeat(n_t, 0), 0.3 * s.repeat(n_s, 1), 0.5 + 0 * s.repeat(n_s, 1)], -1
    )
    radii = np.full(n_s, 0.05)
    clearance = np.linspace(0.2, -0.01, n_t)[:, None].repeat(n_s, 1)  # approaches, then touches
    segments = np.stack([centres[:, :-1], centres[:, 1:]], axis=2)  # (T, S-1, 2, 3)
    frames = arm_frames(
        centres,
        radii,
        clearance,
        segments=segments,
        ee_path=centres[:, -1],
        goal=(0.3, 0.3, 0.5),
        n_frames=4,
        size=(200, 160),
    )
    assert frames.shape == (4, 160, 200, 3)

    def redness(f):
        f = f.astype(int)
        return ((f[..., 0] > 140) & (f[..., 1] < 70) & (f[..., 2] < 80)).sum()

    def greenness(f):
        f = f.astype(int)
        return ((f[..., 1] > 120) & (f[..., 0] < 110) & (f[..., 2] < 110)).sum()

    # The colour bar holds both colours in every frame; the spheres add green early, red late.
    assert greenness(frames[0]) > greenness(frames[-1]) and redness(frames[-1]) > redness(frames[0])
    path = save_arm_animation(tmp_path / "arm.mp4", centres, radii, clearance, n_frames=4, size=(200, 160), fps=4)
    assert read_animation(path).shape == (4, 160, 200, 3)
    with pytest.raises(ValueError, match=r"clearance must have shape \(T, S\)"):
        arm_frames(centres, radii, clearance[:, :2])
