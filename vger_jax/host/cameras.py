"""Pinhole intrinsics, look-at poses and camera paths that mirror Seva's presets.

The paths follow ``seva.geometry.get_preset_pose_fov`` (Stability-AI/stable-virtual-camera):
the same preset names, the same shapes of motion, the same FOV schedule for the zooms, and
frame 0 is always the input view. Seva works in a normalised scene whose units have no
metric meaning; here the sizes that Seva fixes in its own units (spiral radii, how far a
``move-*`` goes) are given as fractions of the distance from the input camera to the
look-at point, so a path keeps its shape whatever the scene's scale.

Conventions: OpenCV cameras (x right, y down, z forward), c2w 4x4, K in pixels, angles in
degrees in the public functions.
"""

from __future__ import annotations

import numpy as np

from vger_jax.host.interface import Cameras

# Seva's DEFAULT_FOV_RAD (54 degrees), measured across the longer image side.
DEFAULT_FOV_DEG = 54.0

CAMERA_PRESETS = (
    "orbit",
    "spiral",
    "lemniscate",
    "zoom-in",
    "zoom-out",
    "dolly zoom-in",
    "dolly zoom-out",
    "move-forward",
    "move-backward",
    "move-up",
    "move-down",
    "move-left",
    "move-right",
)


def intrinsics_from_fov(fov_deg: float, width: int, height: int) -> np.ndarray:
    """(3, 3) pixel intrinsics of a centred pinhole with ``fov_deg`` across the longer side.

    This is Seva's ``get_default_intrinsics`` scaled to pixels: square pixels, principal
    point at the image centre, the field of view measured along max(width, height).
    """
    if not 0.0 < fov_deg < 180.0:
        raise ValueError(f"field of view must be in (0, 180) degrees, got {fov_deg}")
    if width < 1 or height < 1:
        raise ValueError(f"image size must be positive, got {width}x{height}")
    focal = 0.5 * max(width, height) / np.tan(0.5 * np.deg2rad(fov_deg))
    return np.array([[focal, 0.0, 0.5 * width], [0.0, focal, 0.5 * height], [0.0, 0.0, 1.0]])


def fov_from_intrinsics(K: np.ndarray, width: int, height: int) -> float:
    """Field of view in degrees across the longer side (inverse of ``intrinsics_from_fov``)."""
    K = np.asarray(K, np.float64)
    focal = K[0, 0] if width >= height else K[1, 1]
    return float(np.rad2deg(2.0 * np.arctan(0.5 * max(width, height) / focal)))


def look_at_c2w(eye: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """OpenCV camera-to-world poses looking from ``eye`` at ``target``.

    Args:
      eye: (..., 3) camera centres. target: (3,) or (..., 3). up: (3,) or (..., 3) world
        direction that appears upwards in the image (-y of the camera).
    Returns: (..., 4, 4) c2w. Raises ValueError when the view direction is parallel to ``up``.
    """
    eye = np.asarray(eye, np.float64)
    target = np.asarray(target, np.float64)
    up = np.asarray(up, np.float64)
    forward = target - eye
    norm = np.linalg.norm(forward, axis=-1, keepdims=True)
    if np.any(norm < 1e-12):
        raise ValueError("look_at_c2w: eye and target coincide")
    forward = forward / norm
    right = np.cross(forward, np.broadcast_to(up, forward.shape))
    rnorm = np.linalg.norm(right, axis=-1, keepdims=True)
    if np.any(rnorm < 1e-9):
        raise ValueError("look_at_c2w: the view direction is parallel to 'up'; choose another up vector")
    right = right / rnorm
    down = np.cross(forward, right)
    c2w = np.zeros(eye.shape[:-1] + (4, 4))
    c2w[..., :3, 0] = right
    c2w[..., :3, 1] = down
    c2w[..., :3, 2] = forward
    c2w[..., :3, 3] = eye
    c2w[..., 3, 3] = 1.0
    return c2w


def look_at_camera(
    eye, target, width: int, height: int, fov_deg: float = DEFAULT_FOV_DEG, up=(0.0, 0.0, 1.0)
) -> Cameras:
    """One camera at ``eye`` looking at ``target`` with a centred pinhole of ``fov_deg``."""
    return Cameras(
        K=intrinsics_from_fov(fov_deg, width, height)[None],
        c2w=look_at_c2w(eye, target, up)[None],
        width=width,
        height=height,
    )


def _rotation_about(axis: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """(N, 3, 3) right-handed rotations by ``angles`` (radians) about the unit ``axis``."""
    axis = axis / np.linalg.norm(axis)
    x, y, z = axis
    cross = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    s, c = np.sin(angles)[:, None, None], np.cos(angles)[:, None, None]
    return c * np.eye(3) + s * cross + (1.0 - c) * np.outer(axis, axis)


def _fractions(n_frames: int, endpoint: bool) -> np.ndarray:
    # Seva's paths: closed loops leave out the endpoint (it equals frame 0); open moves keep it.
    if endpoint:
        return np.linspace(0.0, 1.0, n_frames)
    return np.linspace(0.0, 1.0, n_frames + 1)[:-1]


def camera_path(
    preset: str,
    n_frames: int,
    input_camera: Cameras,
    look_at,
    up=None,
    *,
    orbit_degrees: float = 360.0,
    lemniscate_degrees: float = 60.0,
    spiral_radii=(0.15, 0.15, 0.06),
    spiral_rotations: float = 2.0,
    spiral_z_rate: float = 0.5,
    move_fraction: float = 0.4,
    zoom_factor: float | None = None,
) -> Cameras:
    """``n_frames`` cameras along one of Seva's presets; frame 0 is ``input_camera``.

    Args:
      preset: one of ``CAMERA_PRESETS``.
      n_frames: number of cameras, >= 1.
      input_camera: the input view (one camera); its intrinsics are kept (zooms scale the
        focal length).
      look_at: (3,) point the camera keeps looking at (the orbit's centre).
      up: (3,) world up; None takes the input camera's up (-y), as Seva does.
      orbit_degrees: arc of "orbit" (Seva: 360, endpoint excluded), right-handed about ``up``.
      lemniscate_degrees: opening angle of the figure-eight seen from the look-at point
        (Seva: 60).
      spiral_radii: (x, y, z) radii of "spiral" as fractions of the look-at distance (Seva:
        (0.5, 0.5, 0.2) at a focus depth of 3.25 of its units, i.e. ~(0.15, 0.15, 0.06)).
      spiral_rotations, spiral_z_rate: Seva's n_rots = 2 and zrate = 0.5.
      move_fraction: length of "move-*" and "dolly *" as a fraction of the look-at distance
        (Seva moves 0.99 of its units).
      zoom_factor: final FOV / initial FOV of the zooms (Seva: 0.28 for zoom-in, 1.5 for out).

    Every camera but frame 0 is a look-at pose; a fixed camera-frame correction makes frame
    0 exactly the input pose (an identity when the input already looks at ``look_at``).
    """
    if int(n_frames) != n_frames or n_frames < 1:
        raise ValueError(f"a camera path needs n_frames >= 1, got {n_frames}")
    n_frames = int(n_frames)
    if preset not in CAMERA_PRESETS:
        raise ValueError(f"unknown camera preset {preset!r}; valid presets: {', '.join(CAMERA_PRESETS)}")
    if len(input_camera) != 1:
        raise ValueError(f"camera_path needs one input camera, got {len(input_camera)}")
    c2w0 = input_camera.c2w[0]
    eye0 = c2w0[:3, 3]
    look_at = np.asarray(look_at, np.float64)
    up = -c2w0[:3, 1] if up is None else np.asarray(up, np.float64)
    up = up / np.linalg.norm(up)
    to_target = look_at - eye0
    distance = float(np.linalg.norm(to_target))
    if distance < 1e-9:
        raise ValueError("camera_path: the input camera sits at the look-at point")
    fov0 = np.deg2rad(fov_from_intrinsics(input_camera.K[0], input_camera.width, input_camera.height))
    fovs = np.full(n_frames, fov0)

    if preset == "orbit":
        angles = np.deg2rad(orbit_degrees) * _fractions(n_frames, endpoint=False)
        eyes = np.einsum("nij,j->ni", _rotation_about(up, angles), eye0 - look_at) + look_at
        targets = np.broadcast_to(look_at, eyes.shape)
    elif preset == "lemniscate":
        a = distance * np.tan(np.deg2rad(lemniscate_degrees) / 2.0)
        theta = 2.0 * np.pi * _fractions(n_frames, endpoint=False) + np.pi / 2.0
        denom = 1.0 + np.sin(theta) ** 2
        offsets_cam = np.stack(
            [a * np.cos(theta) / denom, a * np.cos(theta) * np.sin(theta) / denom, np.zeros_like(theta)], axis=-1
        )
        eyes = eye0 + offsets_cam @ c2w0[:3, :3].T
        targets = np.broadcast_to(look_at, eyes.shape)
    elif preset == "spiral":
        # Seva's generate_spiral_path in OpenCV axes: offsets in the input camera's frame,
        # looking at a focus point on the input's optical axis at the look-at distance.
        rx, ry, rz = np.asarray(spiral_radii, np.float64) * distance
        theta = 2.0 * np.pi * spiral_rotations * _fractions(n_frames, endpoint=False)
        offsets_cam = np.stack(
            [rx * (np.cos(theta) - 1.0), ry * np.sin(theta), rz * np.sin(theta * spiral_z_rate)], axis=-1
        )
        eyes = eye0 + offsets_cam @ c2w0[:3, :3].T
        focus = eye0 + distance * c2w0[:3, 2]
        targets = np.broadcast_to(focus, eyes.shape)
    else:
        if preset.startswith("move-") or preset.startswith("dolly"):
            if preset.startswith("move-"):
                direction = preset.removeprefix("move-")
            else:  # Seva: dolly zoom-in moves back while narrowing the FOV, zoom-out forward
                direction = "backward" if preset == "dolly zoom-in" else "forward"
            vectors = {
                "forward": to_target,
                "backward": -to_target,
                "up": up,
                "down": -up,
                "right": np.cross(to_target, up),
                "left": -np.cross(to_target, up),
            }
            v = vectors[direction]
            v = v / np.linalg.norm(v)
            eyes = eye0 + np.outer(_fractions(n_frames, endpoint=True) * move_fraction * distance, v)
        else:
            eyes = np.broadcast_to(eye0, (n_frames, 3))
        targets = np.broadcast_to(look_at, eyes.shape)
        if "zoom" in preset:
            factor = zoom_factor if zoom_factor is not None else (0.28 if preset.endswith("zoom-in") else 1.5)
            fov_end = factor * fov0
            if not 0.0 < fov_end < np.pi:
                raise ValueError(f"zoom_factor {factor} takes the field of view out of (0, 180) degrees")
            fovs = fov0 + _fractions(n_frames, endpoint=True) * (fov_end - fov0)

    poses = look_at_c2w(eyes, targets, up)
    # Right-multiplying by a camera-frame correction keeps every camera's motion and makes
    # frame 0 the input pose exactly.
    correction = np.linalg.inv(poses[0]) @ c2w0
    poses = poses @ correction
    # Re-orthonormalise: the product above drifts by ~1e-16, but Cameras checks rotations.
    u, _, vt = np.linalg.svd(poses[:, :3, :3])
    poses[:, :3, :3] = u @ vt
    poses[0] = c2w0

    K = np.repeat(input_camera.K[:1], n_frames, axis=0)
    focal_scale = np.tan(0.5 * fov0) / np.tan(0.5 * fovs)
    K[:, 0, 0] *= focal_scale
    K[:, 1, 1] *= focal_scale
    return Cameras(K=K, c2w=poses, width=input_camera.width, height=input_camera.height)
