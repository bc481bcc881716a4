# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     notebook_metadata_filter: -jupytext.text_representation.jupytext_version
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # A perspective scene end to end: camera-space normals, a depth jump and a sparse depth prior
#
# Photometric stereo and networks give camera-space normals, seen by a pinhole camera, and the
# surfaces they see have depth jumps. This notebook renders such a scene with its exact normals,
# adds noise of the size networks give, and recovers its depth three ways with
# `heightrecon.reconstruct_depth`:
#
# - least squares, which gives the depth up to scale and smears the jump;
# - the robust method (`method="robust"`), which keeps the jump;
# - both with a sparse depth prior (1 % of the pixels, noisy), which fixes the scale.

# %%
import os

import matplotlib.pyplot as plt
import numpy as np

import heightrecon as hr
from heightrecon import surfaces

SIZE = int(os.environ.get("HEIGHTRECON_NOTEBOOK_SIZE", "64"))  # small by default; any size works
rng = np.random.default_rng(0)

# %% [markdown]
# ## The scene
#
# `surfaces.spiral` is a spiral ramp around a hole (masked out) on a hill: one turn climbs 0.15 W,
# so a cliff of that height runs from the hole to the left edge, and the surface connects around
# the hole. `surfaces.seen_by` places it at distance 3 in front of a camera with a focal length of
# W pixels, heights towards the camera, and gives its depth and exact camera-space normals (OpenCV
# frame: x right, y down, z forward, normals towards the camera).

# %%
scene = surfaces.spiral((SIZE, SIZE))
camera = hr.Camera(fx=SIZE, fy=SIZE, cx=(SIZE - 1) / 2, cy=(SIZE - 1) / 2)
depth, normals = surfaces.seen_by(scene, camera, distance=3.0)
noisy = normals + 0.03 * rng.standard_normal(normals.shape)
noisy /= np.linalg.norm(noisy, axis=-1, keepdims=True)
noisy = np.where(scene.mask[..., None], noisy, 0.0).astype(np.float32)
inside = scene.mask
low, high = depth[inside].min(), depth[inside].max()
print(f"{SIZE} x {SIZE} pixels, {inside.sum()} inside the mask; depth {low:.3f} .. {high:.3f}")

# %% [markdown]
# ## A sparse depth prior
#
# A depth sensor (or a few triangulated points) knows the depth at 1 % of the pixels, with noise
# of 0.3 % of the distance. Its weight is 0 elsewhere, where the depth may be anything.

# %%
known = inside & (rng.uniform(size=inside.shape) < 0.01)
measured = np.where(known, depth * (1 + 0.003 * rng.standard_normal(depth.shape)), np.nan)
print(f"{known.sum()} pixels with a known depth, noise {0.003 * depth[known].mean():.4f} on average")


def made(estimate):
    """Mean absolute depth error over the scene's pixels, no scale or offset removed."""
    return float(np.mean(np.abs(np.asarray(estimate, np.float64)[inside] - depth[inside])))


def jump(estimate):
    """The depth difference across the cliff, pixels four apart (the truth's is printed below)."""
    r0, c0, r1, c1 = scene.across
    e = np.asarray(estimate, np.float64)
    return float(np.median(e[r1, c1] - e[r0, c0]))


# %% [markdown]
# ## Without the prior: the depth up to scale
#
# `reconstruct_depth` integrates the log-depth slopes of the normals; without a prior the depth is
# known up to scale, so its error is measured after the best scale (the median ratio).


# %%
def best_scale(estimate):
    estimate = np.asarray(estimate, np.float64)
    return estimate * np.median(depth[inside] / estimate[inside])


plain = best_scale(hr.reconstruct_depth(noisy, camera, "pixel-centred", mask=inside).depth)
robust = hr.reconstruct_depth(noisy, camera, "pixel-centred", method="robust", mask=inside)
print(f"truth:          jump {jump(depth):+.3f}")
print(f"least squares:  MADE {made(plain):.3f}  jump {jump(plain):+.3f}")
print(f"robust:         MADE {made(best_scale(robust.depth)):.3f}  jump {jump(best_scale(robust.depth)):+.3f}")
print(f"robust: converged {bool(robust.log_depth.converged)}")

# %% [markdown]
# Least squares spreads the cliff over the whole map: the depth difference across it is a small
# part of the truth's, and the error is large everywhere. The robust method cuts the equations
# across the cliff (their residuals are large for both samples) and recovers the jump from the
# surface's connection around the hole.
#
# ## With the prior: the depth itself
#
# The prior acts on log depth, `w (log z − log d)²` at each known pixel, beside the squared slope
# residuals of about four equations per pixel. Its weight sets how far the surface is pulled
# towards the noisy samples: a weight near `(slope noise / depth noise)²` (here, with the normals'
# noise of 0.03 over a focal length of 64 pixels against 0.3 % of log depth, about 2e-2) pins the
# surface to them, a smaller one lets the slopes shape it and the prior fix only the scale.

# %%
print("weight   least squares: MADE   jump   robust: MADE   jump")
for w in (1.0, 1e-1, 1e-2, 1e-3):
    weight = np.where(known, w, 0.0)
    fixed = hr.reconstruct_depth(noisy, camera, "pixel-centred", mask=inside, prior_depth=measured, prior_weight=weight)
    kept = hr.reconstruct_depth(
        noisy, camera, "pixel-centred", method="robust", mask=inside, prior_depth=measured, prior_weight=weight
    )
    plain_part = f"{made(fixed.depth):>19.3f} {jump(fixed.depth):+7.3f}"
    print(f"{w:<8g} {plain_part} {made(kept.depth):>13.3f} {jump(kept.depth):+7.3f}")

# %% [markdown]
# With the weight at 1e-3 the robust method's depth, scale included, is within half the prior's
# own noise on average and keeps the jump; least squares with the same prior keeps the smeared
# cliff. The maps below are the errors at that weight.

# %%
weight = np.where(known, 1e-3, 0.0)
fixed = hr.reconstruct_depth(noisy, camera, "pixel-centred", mask=inside, prior_depth=measured, prior_weight=weight)
kept = hr.reconstruct_depth(
    noisy, camera, "pixel-centred", method="robust", mask=inside, prior_depth=measured, prior_weight=weight
)
fig, axes = plt.subplots(1, 3, figsize=(10, 3))
axes[0].imshow(np.where(inside[..., None], (noisy + 1) / 2, 1.0))
axes[0].set_title("camera-space normals")
limit = float(np.max(np.abs(np.asarray(fixed.depth)[inside] - depth[inside])))
shown = (("least squares + prior", fixed.depth), ("robust + prior", kept.depth))
for axis, (label, estimate) in zip(axes[1:], shown, strict=True):
    image = axis.imshow(np.where(inside, np.asarray(estimate) - depth, np.nan), cmap="RdBu", vmin=-limit, vmax=limit)
    axis.set_title(f"{label}: depth error")
for axis in axes:
    axis.set_axis_off()
fig.colorbar(image, ax=axes[1:], shrink=0.8)
plt.show()
