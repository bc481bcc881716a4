"""Write the three notebooks from their cells (outputs are left empty: running them makes them).

python notebooks/build.py
"""

from __future__ import annotations

from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

HERE = Path(__file__).parent

SIZE = """import os
SIZE = int(os.environ.get("HEIGHTRECON_NOTEBOOK_SIZE", "128"))  # small by default; any size works"""


def notebook(cells: list[tuple[str, str]]) -> nbformat.NotebookNode:
    nb = new_notebook()
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nb.metadata["language_info"] = {"name": "python"}
    nb.cells = [new_markdown_cell(src) if kind == "md" else new_code_cell(src) for kind, src in cells]
    return nb


SEED_EXAMPLE = [
    (
        "md",
        """# The seed's brick example, end to end

D. Eberly's *Reconstructing a Height Field from a Normal Map*, Section 2.5, makes a normal map from
a brick texture: texture → intensity → height field → centred differences with wrap-around and
scale 4 (Eq 6, Eq 11), left-handed (Section 2.3) → 8-bit colour. This notebook redoes every step
with `heightrecon`, checks the result against the author's own file byte for byte, draws the
figures of Section 2.5, and then inverts the map (Section 3).""",
    ),
    (
        "code",
        """import jax
jax.config.update("jax_enable_x64", True)

import matplotlib.pyplot as plt
import numpy as np

import heightrecon as hr
from heightrecon.baselines import frankot_chellappa, pixel_gradients, simchony
from heightrecon.data import bricks_paths
from heightrecon.io import read_image

texture_path, normal_path = bricks_paths()
texture = read_image(texture_path)
print(texture.shape, texture.dtype, "alpha is 255 everywhere:", bool((texture[..., 3] == 255).all()))""",
    ),
    (
        "md",
        "**Figure 2.1** the RGB brick texture and **Figure 2.2** its intensity "
        "`I = (0.2125 R + 0.7154 G + 0.0721 B) / 255`.",
    ),
    (
        "code",
        """height = hr.intensity(texture)
fig, axes = plt.subplots(1, 2, figsize=(9, 4.5))
axes[0].imshow(texture[..., :3]); axes[0].set_title("Figure 2.1: texture")
axes[1].imshow(height, cmap="gray", vmin=0, vmax=1); axes[1].set_title("Figure 2.2: intensity")
for ax in axes: ax.axis("off")
plt.show()""",
    ),
    ("md", "**Figure 2.3** a small portion of the height field as a solid mesh and in wireframe."),
    (
        "code",
        """patch = np.asarray(height)[:48, :48]
rows, cols = np.mgrid[:48, :48]
fig = plt.figure(figsize=(10, 4))
for k, style in enumerate(("solid", "wireframe")):
    ax = fig.add_subplot(1, 2, k + 1, projection="3d")
    if style == "solid":
        ax.plot_surface(cols, rows, 8 * patch, cmap="copper", linewidth=0)
    else:
        ax.plot_wireframe(cols, rows, 8 * patch, linewidth=0.4, color="k")
    ax.set_title(f"Figure 2.3: {style}"); ax.set_axis_off(); ax.view_init(55, -60)
plt.show()""",
    ),
    (
        "md",
        """**Figure 2.4** the normal map. `seed_example()` is the discretization of Section 2.5: centred
differences, wrap-around, `σx = σy = 4`, left-handed, and y taken up the image (the author's tool
stored images bottom-up). The encoder truncates `127.5 (n + 1)` as the listing does.""",
    ),
    (
        "code",
        """disc = hr.seed_example()
codes = np.asarray(hr.encode(hr.normals_from_height(height, disc), bits=8, rounding="truncate"))
authors = read_image(normal_path)[..., :3]
print("pixels that differ from the author's BricksNormal.png:", int(np.any(codes != authors, axis=-1).sum()))
fig, axes = plt.subplots(1, 2, figsize=(9, 4.5))
axes[0].imshow(codes); axes[0].set_title("Figure 2.4: made here")
axes[1].imshow(authors); axes[1].set_title("the author's file")
for ax in axes: ax.axis("off")
plt.show()""",
    ),
    (
        "md",
        """**Figures 2.5 and 2.6** a square with the texture tiled twice in each direction, lit by a
directional light, without and with the normal map modulating the (Lambertian) lighting.""",
    ),
    (
        "code",
        """normals = np.asarray(hr.decode(codes, rounding="truncate"))
light = np.array([0.5, 0.4, 0.77]); light /= np.linalg.norm(light)
albedo = np.tile(texture[..., :3] / 255.0, (2, 2, 1))
flat = albedo * light[2]
bumped = albedo * np.clip(np.tile(normals, (2, 2, 1)) @ light, 0, 1)[..., None]
fig, axes = plt.subplots(1, 2, figsize=(10, 5))
axes[0].imshow(np.clip(flat, 0, 1)); axes[0].set_title("Figure 2.5: no bump mapping")
axes[1].imshow(np.clip(bumped, 0, 1)); axes[1].set_title("Figure 2.6: bump mapped")
for ax in axes: ax.axis("off")
plt.show()""",
    ),
    (
        "md",
        """## Reconstructing the height field (Section 3)

The telescoping inverse of Section 3.2, the least-squares solve that `method="auto"` picks for this
discretization, and the two literature baselines invert the author's file. The codes are decoded
with the rule that made them (truncation: each code stands for the centre of its interval). The
error is measured modulo the null space (the four free constants of Section 3.2), in grey levels
(height × 255).""",
    ),
    (
        "code",
        """results = {}
for method in ("telescoping", "auto"):
    r = hr.reconstruct(normals, disc, method=method, bits=8)
    results[r.method if method == "telescoping" else f"auto ({r.method})"] = r.height
results["frankot-chellappa"] = frankot_chellappa(*pixel_gradients(normals, disc))
results["simchony"] = simchony(*pixel_gradients(normals, disc))
errors = {name: np.asarray(hr.error_modulo_null_space(h, height, disc)) for name, h in results.items()}
for name, e in errors.items():
    print(f"{name:>18}: RMSE {255 * np.sqrt(np.mean(e**2)):.3f} grey levels, max {255 * np.abs(e).max():.2f}")""",
    ),
    (
        "code",
        """fig, axes = plt.subplots(2, len(errors), figsize=(3 * len(errors), 6.2), squeeze=False)
for k, (name, e) in enumerate(errors.items()):
    axes[0, k].imshow(np.asarray(results[name]), cmap="gray"); axes[0, k].set_title(name)
    limit = 255 * np.abs(e).max()
    im = axes[1, k].imshow(255 * e, cmap="RdBu", vmin=-limit, vmax=limit)
    axes[1, k].set_title(f"error (grey levels)")
    fig.colorbar(im, ax=axes[1, k], fraction=0.046)
for ax in axes.ravel(): ax.axis("off")
plt.tight_layout(); plt.show()""",
    ),
    (
        "md",
        """The consistency conditions (Eq 18, 20, 22, 24) of the 8-bit map: on the exact float map they
vanish; quantization leaves residuals of a few code steps summed along each row and column.""",
    ),
    (
        "code",
        """exact = hr.reconstruct(hr.normals_from_height(height, disc), disc, method="telescoping")
quantized = hr.reconstruct(normals, disc, method="telescoping", bits=8)
print("largest consistency residual, float map:", float(exact.max_consistency_residual))
print("largest consistency residual, 8-bit map:", float(quantized.max_consistency_residual))
plt.figure(figsize=(7, 3))
plt.plot(np.asarray(quantized.row_residuals), lw=0.8)
plt.xlabel("image row"); plt.ylabel("row residual (height)"); plt.title("Eq 18/20 on the 8-bit map")
plt.show()""",
    ),
]


NULL_SPACE = [
    (
        "md",
        """# The four degrees of freedom of centred differences

With centred differences and wrap-around on an even grid (Section 3.2) the differences
`h[i+1] - h[i-1]` never link even and odd columns, nor even and odd rows: the map cannot see the
constant and the three checkerboards `(-1)^i`, `(-1)^j`, `(-1)^(i+j)`. This notebook shows the four
modes, what the telescoping inverse does with them on a quantized map, and what a regularizer
does.""",
    ),
    (
        "code",
        SIZE
        + """
import jax
jax.config.update("jax_enable_x64", True)
import matplotlib.pyplot as plt
import numpy as np
import heightrecon as hr
from heightrecon import surfaces
from heightrecon._reconstruct import METHODS

disc = hr.seed_example()""",
    ),
    (
        "md",
        "## The null space\n\nAn orthonormal basis of the null space of the gradient, on an 8 × 8 grid: "
        "one indicator per parity class, whose sums give the constant and the checkerboards.",
    ),
    (
        "code",
        """ns = hr.null_space(disc, (8, 8))
basis = ns.basis()
print("free constants:", ns.dimension, "root pixels (row, column):", ns.root_pixels)
checkerboards = {"constant": basis.sum(0), "(-1)^i": basis[0] - basis[1] + basis[2] - basis[3],
                 "(-1)^j": basis[0] + basis[1] - basis[2] - basis[3],
                 "(-1)^(i+j)": basis[0] - basis[1] - basis[2] + basis[3]}
fig, axes = plt.subplots(2, 4, figsize=(10, 5))
for k in range(4):
    axes[0, k].imshow(basis[k], cmap="gray"); axes[0, k].set_title(f"class {ns.root_pixels[k]}")
for ax, (name, mode) in zip(axes[1], checkerboards.items()):
    p, q = hr.height_gradient(mode, disc)
    ax.imshow(mode, cmap="RdBu"); ax.set_title(f"{name}\\nmax |D h| = {float(max(abs(p).max(), abs(q).max())):.0e}")
for ax in axes.ravel(): ax.set_xticks([]); ax.set_yticks([])
plt.tight_layout(); plt.show()""",
    ),
    (
        "md",
        """## Telescoping on a quantized map

The telescoping inverse is exact on a float map. On an 8-bit map each parity class is integrated
on its own, and the quantization errors of each class add up as an independent random walk. Even
after the four class means are removed (the error modulo the null space), the classes drift apart:
the error is a checkerboard whose amplitude grows away from the root pixels.""",
    ),
    (
        "code",
        """truth = np.asarray(surfaces.gaussian_bumps((SIZE, SIZE)))
truth = (truth - truth.min()) / (truth.max() - truth.min())
codes = np.asarray(hr.encode(hr.normals_from_height(truth, disc), bits=8, rounding="truncate"))
normals = hr.decode(codes, rounding="truncate")
tele = hr.reconstruct(normals, disc, method="telescoping", bits=8)
error = np.asarray(hr.error_modulo_null_space(tele.height, truth, disc))

def spectrum(e):
    return np.log10(np.abs(np.fft.fftshift(np.fft.fft2(e))) + 1e-12)

def show(error, title):
    fig, axes = plt.subplots(1, 3, figsize=(11, 3.4))
    limit = np.abs(error).max()
    im = axes[0].imshow(error, cmap="RdBu", vmin=-limit, vmax=limit); axes[0].set_title(title)
    fig.colorbar(im, ax=axes[0], fraction=0.046)
    axes[1].imshow(error[:16, :16], cmap="RdBu", vmin=-limit, vmax=limit, interpolation="nearest")
    axes[1].set_title("top-left 16 × 16")
    axes[2].imshow(spectrum(error), cmap="magma"); axes[2].set_title("log |FFT| (centre = 0 frequency)")
    for ax in axes: ax.set_xticks([]); ax.set_yticks([])
    plt.tight_layout(); plt.show()

def checkerboard_share(e):
    # Energy in the quarter of frequencies nearest the Nyquist corners, where the free modes live.
    f = np.abs(np.fft.fft2(e)) ** 2
    ky = np.abs(np.fft.fftfreq(e.shape[0]))[:, None]; kx = np.abs(np.fft.fftfreq(e.shape[1]))[None, :]
    near = (np.maximum(kx, ky) > 0.375)
    return f[near].sum() / f.sum()

rmse = np.sqrt(np.mean(error**2))
print(f"telescoping RMSE {rmse:.2e}; share of error energy near Nyquist: {checkerboard_share(error):.0%}")
show(error, "telescoping error (8-bit)")""",
    ),
    (
        "md",
        """## What the regularizer does

Least squares with the same operator averages the quantization noise instead of summing it. Near
the four exact zeros the operator is nearly singular, so whatever noise lies at frequencies close to
π is barely constrained. The FFT solve adds a curvature penalty there whose weight follows from the
map's quantization step (`heightrecon.default_weight`); with weight 0 it is the minimum-norm least
squares solution. The numbers below show how much the weight changes the error on this map, and
how a weight far above the default starts to smooth the surface itself.""",
    ),
    (
        "code",
        """solves = {}
if "fft" in METHODS:
    weight = hr.default_weight(disc, hr.quantization_step(8))
    print("default regularization weight for 8-bit maps:", weight)
    for w in (0.0, weight, 10 * weight, 1000 * weight):
        solves[f"fft, λ = {w:.1e}"] = hr.reconstruct(normals, disc, method=hr.FFT(regularization=w), bits=8).height
else:
    print("No FFT method is registered in this version; showing least squares by", list(METHODS))
    for name in METHODS:
        if name != "telescoping":
            try:
                solves[name] = hr.reconstruct(normals, disc, method=name, bits=8).height
            except ValueError:
                pass
for name, h in solves.items():
    e = np.asarray(hr.error_modulo_null_space(h, truth, disc))
    print(f"{name:>22}: RMSE {np.sqrt(np.mean(e**2)):.2e}, share near Nyquist {checkerboard_share(e):.0%}")
    show(e, name)""",
    ),
]


DIFFERENTIABLE = [
    (
        "md",
        """# `reconstruct` as a differentiable component

`heightrecon.reconstruct` is written in JAX, so gradients flow through it. Here the unknowns are
a (not necessarily integrable) field of slopes; `reconstruct` turns them into the height field of
least error, the height field is shaded under three directional lights, and gradient descent
changes the slopes until the shading matches three target images — a small photometric-stereo
problem solved with `jax.grad` through the solver.""",
    ),
    (
        "code",
        SIZE.replace('"128"', '"64"')
        + """
import time
import jax
jax.config.update("jax_enable_x64", True)  # the descent runs in float32; the check below in float64
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np
import heightrecon as hr
from heightrecon import surfaces
from heightrecon._reconstruct import METHODS

disc = hr.Discretization("one-sided", "wrap", scale=float(SIZE) / 8)
# Prefer the FFT least-squares solve; the telescoping inverse is differentiable too.
METHOD = "fft" if "fft" in METHODS else "telescoping"
print("method:", METHOD)""",
    ),
    (
        "code",
        """truth = jnp.asarray(surfaces.sinusoid((SIZE, SIZE), frequencies=(1, 1), amplitude=0.3)
                    + 0.5 * surfaces.sinusoid((SIZE, SIZE), frequencies=(2, 1), amplitude=0.1), jnp.float32)
lights = jnp.asarray([[0.5, 0.0, 0.87], [-0.25, 0.43, 0.87], [-0.25, -0.43, 0.87]], jnp.float32)

def shading(height):
    normals = hr.normals_from_height(height, disc)
    return jnp.clip(jnp.einsum("hwc,lc->lhw", normals, lights), 0.0, 1.0)

def height_from(slopes):
    p, q = slopes
    return hr.reconstruct(hr.normals_from_slopes(p, q, disc), disc, method=METHOD).height

target = shading(truth)

def loss(slopes):
    return jnp.mean((shading(height_from(slopes)) - target) ** 2)

value_and_grad = jax.jit(jax.value_and_grad(loss))
start_slopes = (jnp.zeros((SIZE, SIZE), jnp.float32), jnp.zeros((SIZE, SIZE), jnp.float32))
fig, axes = plt.subplots(1, 3, figsize=(9, 3))
for ax, image, k in zip(axes, target, range(3)):
    ax.imshow(image, cmap="gray", vmin=0, vmax=1); ax.set_title(f"target under light {k}"); ax.axis("off")
plt.show()""",
    ),
    ("md", "Adam on the slopes, started from a flat surface. Each step differentiates through the solve."),
    (
        "code",
        """slopes = start_slopes
m = jax.tree_util.tree_map(jnp.zeros_like, slopes); v = jax.tree_util.tree_map(jnp.zeros_like, slopes)
rate, b1, b2 = 0.05, 0.9, 0.999
history = []
start = time.perf_counter()
for step in range(1, 201):
    value, grads = value_and_grad(slopes)
    m = jax.tree_util.tree_map(lambda a, g: b1 * a + (1 - b1) * g, m, grads)
    v = jax.tree_util.tree_map(lambda a, g: b2 * a + (1 - b2) * g * g, v, grads)
    slopes = jax.tree_util.tree_map(
        lambda s, a, b: s - rate * (a / (1 - b1**step)) / (jnp.sqrt(b / (1 - b2**step)) + 1e-8), slopes, m, v)
    history.append(float(value))
print(f"{len(history)} steps in {time.perf_counter() - start:.1f} s; loss {history[0]:.2e} -> {history[-1]:.2e}")
recovered = height_from(slopes)
rmse = float(hr.rmse_modulo_null_space(recovered, truth, disc))
print(f"height RMSE modulo the free constant: {rmse:.2e} (height range {float(truth.max() - truth.min()):.2f})")""",
    ),
    (
        "code",
        """fig, axes = plt.subplots(1, 4, figsize=(14, 3.2))
axes[0].semilogy(history); axes[0].set_xlabel("step"); axes[0].set_title("shading loss")
for ax, image, title in zip(axes[1:], (truth, recovered, hr.error_modulo_null_space(recovered, truth, disc)),
                            ("true height", "recovered height", "error modulo the constant")):
    im = ax.imshow(np.asarray(image), cmap="viridis"); ax.set_title(title); ax.axis("off")
    fig.colorbar(im, ax=ax, fraction=0.046)
plt.tight_layout(); plt.show()""",
    ),
    (
        "md",
        "The gradient through `reconstruct` agrees with central finite differences along a random "
        "direction (in float64, at a point where the shading is still far from the target):",
    ),
    (
        "code",
        """point = tuple(0.5 * s.astype(jnp.float64) for s in slopes)
direction = tuple(jax.random.normal(jax.random.PRNGKey(k), s.shape, jnp.float64) for k, s in enumerate(point))
analytic = sum(jnp.vdot(g, d) for g, d in zip(jax.grad(loss)(point), direction))
eps = 1e-5
numeric = (loss(tuple(s + eps * d for s, d in zip(point, direction)))
           - loss(tuple(s - eps * d for s, d in zip(point, direction)))) / (2 * eps)
print(f"directional derivative: jax.grad {float(analytic):.8e}, finite differences {float(numeric):.8e}")
assert abs(float(analytic) - float(numeric)) <= 1e-5 * abs(float(numeric))""",
    ),
]


def main():
    for name, cells in (
        ("01_seed_example", SEED_EXAMPLE),
        ("02_centred_null_space", NULL_SPACE),
        ("03_differentiable", DIFFERENTIABLE),
    ):
        nbformat.write(notebook(cells), HERE / f"{name}.ipynb")


if __name__ == "__main__":
    main()
