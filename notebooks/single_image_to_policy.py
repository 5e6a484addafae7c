# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Single image to policy, step by step
#
# VGER turns one photo into a collision-avoiding motion policy:
#
# 1. a video generator imagines a moving-camera video from the photo;
# 2. a 3D foundation model fuses K of its frames into a dense point cloud;
# 3. a SIREN network learns the cloud's unsigned distance field (UDF) $f(x)$;
# 4. the field becomes a metric that bends a base dynamical system around obstacles,
#    $\dot x = \left[I - \frac{w}{1+w}\,u u^\top\right] g(x)$ with $u = \nabla f/\|\nabla f\|$;
# 5. the policy is rolled out for many starts at once.
#
# The first part runs every stage by hand with the **offline backends**: a known synthetic
# scene is rendered along a camera path (standing in for the video model) and its exact depth
# is fused (standing in for DUSt3R / VGGT). Everything they produce is **synthetic**, and the
# numbers below are not results of the real models. The second part shows the same cells for
# the real models; they explain what they need and skip themselves when it is absent.
# `vger run` does all of this with caching; this notebook shows what happens inside.

# %%
import os

import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

import vger_jax as vj

SMALL = os.environ.get("VGER_SMALL") == "1"  # the tests run the notebook with small settings
SIZE = 64 if SMALL else 192  # frame side, pixels
N_FRAMES, K = (6, 3) if SMALL else (21, 10)  # frames generated; frames fused (paper: K = 10)
UDF_STEPS = 150 if SMALL else 1500
print("jax", jax.__version__, "on", jax.default_backend(), "| small settings" if SMALL else "")

# %% [markdown]
# ## 1. The input image and the (synthetic) video
#
# The scene knows its input camera; its render is "the photo". `RenderedVideo` implements the
# same `VideoGenerator` protocol as the Seva adapter: `generate(image, trajectory, seed)`.

# %%
scene = vj.get_scene("table")
trajectory = scene.video_cameras(N_FRAMES, SIZE, SIZE)  # orbit about the look-at point; frame 0 = input view
photo = np.asarray(vj.render_views(scene, trajectory[0]).rgb[0])
video = vj.RenderedVideo(scene).generate(photo, trajectory, seed=0)
print(video.source, "|", len(video), "frames of", video.frames.shape[1:], "| synthetic:", video.synthetic)

fig, axes = plt.subplots(1, min(6, len(video)), figsize=(12, 2.4))
for ax, i in zip(axes, np.linspace(0, len(video) - 1, len(axes)).round().astype(int)):
    ax.imshow(video.frames[i])
    ax.set_title(f"frame {i}", fontsize=8)
    ax.axis("off")
fig.suptitle("rendered video (synthetic)")
plt.show()

# %% [markdown]
# ## 2. K frames, fused into a cloud; confidence filtering
#
# `subsample_frames` keeps frame 0 (the input view) and spreads the rest uniformly.
# `DepthFusion` implements the `Reconstructor` protocol (synthetic: exact depth at the known
# cameras). Its confidence is geometric (grazing rays and depth edges are low), and
# `filter_by_confidence` applies the kind's default threshold.

# %%
frames = vj.subsample_frames(video, K)
recon = vj.DepthFusion(scene).reconstruct(frames)
kept = vj.filter_by_confidence(recon)
single = vj.SingleViewDepth(scene).reconstruct(frames)
print(f"fused: {len(recon)} points, {len(kept)} kept ({recon.confidence_kind}); single view: {len(single)} points")

fig = plt.figure(figsize=(9, 4))
rng = np.random.default_rng(0)
for j, (label, pts, col) in enumerate(
    [("fused, K frames", kept.points, kept.colors), ("single view", single.points, single.colors)]
):
    idx = rng.choice(len(pts), min(len(pts), 4000), replace=False)
    ax = fig.add_subplot(1, 2, j + 1, projection="3d")
    ax.scatter(*pts[idx].T, c=col[idx] / 255.0, s=0.5)
    ax.set_title(f"{label} ({len(pts)} points, synthetic)", fontsize=9)
plt.show()

# %% [markdown]
# ## 3. The unsigned distance field
#
# `fit_udf` normalises the cloud to $[-1, 1]^3$, subsamples it, and trains the SIREN with
# multi-scale noise queries, exact nearest-neighbour targets and the eikonal term. The returned
# `UDF` is a pytree: `udf(x)` works in the cloud's units (metres here), under `jit`, `vmap`
# and `grad`.

# %%
config = vj.UDFConfig.quick(steps=UDF_STEPS, n_points=2000 if SMALL else 4000)
fit = vj.fit_udf(kept.to_point_cloud(), config)
udf = fit.udf
accuracy = vj.udf_accuracy(udf, fit.training_points, n_queries=4000)
print(f"held-out |f - d| (normalised units): mean {accuracy['training_distribution']['all']['mean']:.4f}")

xs = np.linspace(scene.bounds_min[0], scene.bounds_max[0], 96)
zs = np.linspace(scene.bounds_min[2], scene.bounds_max[2], 96)
grid = np.stack(np.meshgrid(xs, [0.0], zs, indexing="ij"), -1).reshape(-1, 3)
evaluate = jax.jit(lambda field, x: field(x))  # the field is an argument (a pytree), not a constant
learned = np.asarray(evaluate(udf, jnp.asarray(grid, jnp.float32))).reshape(96, 96)
exact = np.abs(scene.signed_distance(grid)).reshape(96, 96)
fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
for ax, values, title in zip(axes, (learned, exact), ("learned UDF", "exact distance")):
    im = ax.contourf(xs, zs, values.T, levels=20)
    ax.set_title(f"{title}, slice y = 0 (m)", fontsize=9)
    fig.colorbar(im, ax=ax)
plt.show()

# %% [markdown]
# ## 4. The policy, rolled out for many starts at once
#
# `make_policy(field, goal)` builds the metric-modulated policy on any field; `rollout` runs
# `lax.scan` over time and `vmap` over starts. We roll out on the learned field and on the
# scene's exact geometry, and measure collisions against the truth.

# %%
goal = jnp.asarray(scene.goals[0], jnp.float32)
n_starts = 4 if SMALL else 32
starts = np.concatenate([scene.starts[:1], rng.uniform(scene.bounds_min, scene.bounds_max, (4 * n_starts, 3))])
clear = scene.signed_distance(starts) > 0.08
starts = jnp.asarray(starts[clear][:n_starts], jnp.float32)
steps = 200 if SMALL else 1000
learned_run = vj.rollout(vj.make_policy(udf, goal), starts, steps=steps, dt=0.01)
exact_run = vj.rollout(vj.make_policy(scene.field, goal), starts, steps=steps, dt=0.01)
for label, run in (("learned UDF", learned_run), ("exact geometry", exact_run)):
    traj = np.asarray(run.trajectories)
    true_clearance = scene.signed_distance(traj.reshape(-1, 3)).reshape(traj.shape[:2]).min(1)
    print(
        f"{label:15s} reached {np.mean(np.asarray(run.reached_step) >= 0):.0%}  "
        f"collided with the truth {np.mean(true_clearance < 0):.0%}  min clearance {true_clearance.min():+.3f} m"
    )

ax = plt.figure(figsize=(5, 5)).add_subplot(projection="3d")
idx = rng.choice(len(kept), min(len(kept), 3000), replace=False)
ax.scatter(*kept.points[idx].T, c="0.6", s=0.3)
for b in range(len(starts)):
    ax.plot(*np.asarray(learned_run.trajectories[b]).T, lw=1.2)
ax.scatter(*np.asarray(goal), c="green", marker="*", s=80)
ax.set_title("rollouts on the learned UDF (synthetic scene)", fontsize=9)
plt.show()

# %% [markdown]
# ## 5. The same, with the real models
#
# With PyTorch, the upstream packages and local weights, the cells below run Seva for the
# video and DUSt3R or VGGT for the cloud (see `docs/ADAPTERS.md` for installation and where to
# get the weights). Weights come from local paths only (here: the adapters' environment
# variables); nothing is downloaded. Without them, each cell says what is missing and skips.


# %%
def real_backend_ready(*names):
    """(ready, reason): whether torch and the named adapters' weights are available."""
    import importlib.util

    if importlib.util.find_spec("torch") is None:
        return False, "PyTorch is not installed (pip install torch)"
    from vger_jax.host import adapters

    for name in names:
        problem = adapters.check_backend(name)
        if problem:
            return False, problem
    return True, ""


ready, reason = real_backend_ready("seva", "vggt")
print("real models:", "available" if ready else f"skipped: {reason}")

# %%
if ready:
    from vger_jax.host import adapters
    from vger_jax.pipeline import load_image

    image = load_image(os.environ.get("VGER_EXAMPLE_IMAGE", "photo.jpg")).rgb
    generator = adapters.make_video_generator("seva")
    reconstructor = adapters.make_reconstructor("vggt")
    from vger_jax.pipeline import RunSettings, video_trajectory

    # The input camera at the origin looking down +z (OpenCV), Seva's 54 degree FOV, an orbit.
    cameras = video_trajectory(RunSettings(video="seva", fusion="vggt"), 576, 576)
    real_video = generator.generate(image, cameras, seed=0)
    real_recon = vj.filter_by_confidence(reconstructor.reconstruct(vj.subsample_frames(real_video, 10)))
    real_fit = vj.fit_udf(
        real_recon.to_point_cloud(),
        vj.UDFConfig.paper(),
        progress_fn=lambda step, total, s: print(f"step {step}/{total}  loss {s['loss']:.2e}"),
    )
    print("real pipeline: UDF fitted to", len(real_recon), "points")
else:
    print("skipped the real-model cells:", reason)
