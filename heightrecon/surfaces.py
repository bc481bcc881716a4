"""Height fields written from their formulas, for tests, benchmarks and the demo.

Each function returns heights of shape ``(H, W)`` sampled on ``x, y ∈ [0, 1)`` (periodic surfaces)
or ``[0, 1]`` (the others), in the working float dtype; the scenes with depth jumps (`ledge`,
`spiral`) return a `Scene` in pixel units, in float64 NumPy, with their exact slopes.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from ._arrays import Height

#: An image size ``(H, W)``.
Shape = tuple[int, int]


def _grid(shape: Shape, periodic: bool):
    height, width = shape
    if periodic:
        x = np.arange(width) / width
        y = np.arange(height) / height
    else:
        x = np.linspace(0.0, 1.0, width)
        y = np.linspace(0.0, 1.0, height)
    return np.meshgrid(x, y)


def _as_float(h: np.ndarray):
    return jnp.asarray(h, dtype=jnp.result_type(float))


def sinusoid(shape: Shape, *, frequencies: tuple[float, float] = (2, 3), amplitude: float = 0.5) -> Height:
    """``a sin(2π fx x) cos(2π fy y)``: smooth and periodic."""
    x, y = _grid(shape, periodic=True)
    fx, fy = frequencies
    return _as_float(amplitude * np.sin(2 * np.pi * fx * x) * np.cos(2 * np.pi * fy * y))


def gaussian_bumps(shape: Shape, *, seed: int = 0, count: int = 6, width: float = 0.08) -> Height:
    """A sum of Gaussian bumps of random sign at random places."""
    rng = np.random.default_rng(seed)
    x, y = _grid(shape, periodic=False)
    h = np.zeros(x.shape)
    for cx, cy, a in zip(
        rng.uniform(0.15, 0.85, count), rng.uniform(0.15, 0.85, count), rng.uniform(-1, 1, count), strict=True
    ):
        h += a * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * width**2))
    return _as_float(h)


def peaks(shape: Shape) -> Height:
    """The classic "peaks" function on ``[-3, 3]²``, scaled to a height range of about 1."""
    x, y = _grid(shape, periodic=False)
    x, y = 6 * x - 3, 6 * y - 3
    z = (
        3 * (1 - x) ** 2 * np.exp(-(x**2) - (y + 1) ** 2)
        - 10 * (x / 5 - x**3 - y**5) * np.exp(-(x**2) - y**2)
        - np.exp(-((x + 1) ** 2) - y**2) / 3
    )
    return _as_float(z / 16)


def cone(shape: Shape, *, apex: tuple[float, float] = (0.5, 0.5), radius: float = 0.4) -> Height:
    """A cone (tent) ``max(0, 1 - r/R)``: slope discontinuities at the apex and the rim."""
    x, y = _grid(shape, periodic=False)
    r = np.hypot(x - apex[0], y - apex[1])
    return _as_float(np.maximum(0.0, 1 - r / radius))


def sphere_cap(shape: Shape, *, radius: float = 0.6, centre: tuple[float, float] = (0.5, 0.5)) -> Height:
    """The cap of a sphere of `radius` sticking out of the plane, ``sqrt(R² - r²) - R/2``."""
    x, y = _grid(shape, periodic=False)
    r2 = (x - centre[0]) ** 2 + (y - centre[1]) ** 2
    base = radius / 2
    return _as_float(np.maximum(np.sqrt(np.maximum(radius**2 - r2, 0.0)), base) - base)


def vase(shape: Shape) -> Height:
    """The "vase" profile: a surface of revolution about the y axis (a standard test shape)."""
    x, y = _grid(shape, periodic=False)
    yy = 1.6 * y - 0.8
    profile = 0.15 * (1 + np.cos(2 * np.pi * yy)) + 0.1 * np.sin(np.pi * (yy + 0.8) / 1.6) + 0.05
    xx = x - 0.5
    return _as_float(np.sqrt(np.maximum(profile**2 - xx**2, 0.0)))


def bricks(
    shape: Shape = (256, 256),
    *,
    rows: int = 8,
    columns: int = 4,
    mortar: float = 0.06,
    bevel: float = 0.04,
    seed: int = 0,
) -> Height:
    """A procedural brick wall in ``[0, 1]``, tileable: raised bricks with bevelled edges, offset
    courses, mortar grooves and a little surface texture.

    The default data of `heightrecon demo`; shaped like the seed's brick example (Section 2.5).
    """
    height, width = shape
    rng = np.random.default_rng(seed)
    y = (np.arange(height) + 0.5) / height * rows
    x = (np.arange(width) + 0.5) / width * columns
    xx, yy = np.meshgrid(x, y)
    course = np.floor(yy).astype(int)
    xs = xx + 0.5 * (course % 2)
    fx = xs - np.floor(xs)
    fy = yy - np.floor(yy)
    # Distance to the nearest mortar line, in brick-height units.
    d = np.minimum(np.minimum(fy, 1 - fy), np.minimum(fx, 1 - fx) * (rows / columns) * width / height)
    profile = np.clip((d - mortar / 2) / bevel, 0.0, 1.0)
    brick_id = course * 1000 + np.floor(xs).astype(int) % columns
    tone = rng.uniform(0.75, 1.0, size=(rows + 1) * 1000)[brick_id % ((rows + 1) * 1000)]
    kx, ky = np.meshgrid(np.arange(width) / width, np.arange(height) / height)
    texture = 0.03 * np.sin(2 * np.pi * (7 * kx + 3 * ky)) * np.sin(2 * np.pi * (5 * ky - 2 * kx))
    h = 0.1 + 0.8 * profile * tone + texture * profile
    return _as_float(np.clip(h, 0.0, 1.0))


class Scene(NamedTuple):
    """A height field with a depth jump and its exact slopes at the pixels, in pixel units (one
    unit of height per pixel of width), as rendering gives them: the slopes of each piece, not
    differences across the jump.

    - `height`: ``(H, W)``; `gx`, `gy`: ``∂h/∂x`` along the columns and ``∂h/∂y`` down the rows.
    - `mask`: the pixels that belong to the surface (`None`: all of them).
    - `jump`: the height of the jump; `across`: ``(r0, c0, r1, c1)``, index arrays of pairs of
      pixels four apart on either side of the jump, ``h[r1, c1] − h[r0, c0]`` being `jump` plus
      the smooth part (a method may place the cut a pixel off).
    """

    height: np.ndarray
    gx: np.ndarray
    gy: np.ndarray
    mask: np.ndarray | None
    jump: float
    across: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def _bump(x, y, centre, amplitude, width):
    b = amplitude * np.exp(-((x - centre[0]) ** 2 + (y - centre[1]) ** 2) / (2 * width**2))
    return b, -b * (x - centre[0]) / width**2, -b * (y - centre[1]) / width**2


def ledge(shape: Shape, *, jump: float | None = None, end: float = 0.3, bump: float = 0.3) -> Scene:
    """A cliff of height `jump` (default 0.15 W) down the middle column from the top row to the
    row ``end · H``, below which it opens into a ramp that widens by half a pixel per row, on a
    Gaussian hill of height ``bump · W``. The two sides connect around the cliff's end, so the jump
    is what integrating around it gives, and the cliff is the shortest cut that explains it
    (``end < 1/2``). With ``jump=0``, the hill alone."""
    height, width = shape
    jump = 0.15 * width if jump is None else float(jump)
    y, x = np.mgrid[0:height, 0:width].astype(np.float64)
    u = x - (width / 2 - 0.5)  # the cliff lies between two columns
    w = np.maximum(0.0, y - end * height) * 0.5  # the ramp's half width; 0 is the cliff
    opened = w > 0
    w_safe = np.where(opened, w, 1.0)
    t = np.where(opened, np.tanh(u / w_safe), np.sign(u))
    sech2 = np.where(opened, 1 - t**2, 0.0)
    b, bx, by = _bump(x, y, (0.3 * width, 0.6 * height), bump * width, 0.25 * width)
    h = b + jump * 0.5 * (1 + t)
    gx = bx + jump * 0.5 * sech2 / w_safe
    gy = by + jump * np.where(opened, -0.5 * sech2 * u / w_safe**2 * 0.5, 0.0)
    rows = np.arange(int(end * height) - 2)
    left = np.full(rows.size, width // 2 - 1)
    return Scene(h, gx, gy, None, jump, (rows, left - 3, rows, left + 4))


def spiral(shape: Shape, *, jump: float | None = None, centre: float = 0.3, hole: float = 0.06) -> Scene:
    """A spiral ramp ``jump · θ / 2π`` about a point at ``(centre · W, H/2)``, on a Gaussian hill:
    one turn climbs `jump` (default 0.15 W), so a cliff of that height runs from the hole
    (radius ``hole · W``, masked out) to the left edge, the shortest cut from the hole to the
    boundary (``centre < 1/2``). The surface connects around the hole."""
    height, width = shape
    jump = 0.15 * width if jump is None else float(jump)
    y, x = np.mgrid[0:height, 0:width].astype(np.float64)
    cx, cy = centre * width, height / 2 - 0.5  # the cliff lies between two rows
    dx, dy = x - cx, y - cy
    r2 = dx**2 + dy**2
    theta = np.arctan2(dy, dx)  # ±π on the ray to the left: the cut
    b, bx, by = _bump(x, y, (0.6 * width, 0.4 * height), 0.2 * width, 0.3 * width)
    h = b + jump * (theta + np.pi) / (2 * np.pi)
    gx = bx + jump / (2 * np.pi) * (-dy) / r2
    gy = by + jump / (2 * np.pi) * dx / r2
    mask = r2 > (hole * width) ** 2
    columns = np.arange(int(cx - hole * width) - 1)
    above = np.full(columns.size, height // 2 - 1)
    return Scene(h, gx, gy, mask, jump, (above - 3, columns, above + 4, columns))


def seen_by(scene: Scene, camera, distance: float = 3.0) -> tuple[np.ndarray, np.ndarray]:
    """``(depth, normals)``: `scene` as a depth map in front of a perspective `camera` (a
    `heightrecon.Camera`) and its exact camera-space unit normals (OpenCV frame, towards the
    camera), NaN outside the scene's mask.

    The surface faces the camera at `distance`, heights towards it: ``z = d (1 − h / f)``, with
    ``f = √(fx fy)``, so that one unit of height is one pixel's lateral extent at that distance and
    the surface's slopes are the scene's. The normals are the log-depth model's
    (`heightrecon.normals_from_depth`) with the exact slopes of ``log z`` in place of differences.
    """
    focal = float(np.sqrt(camera.fx * camera.fy))
    depth = distance * (1 - scene.height / focal)
    if np.any(depth <= 0):
        raise ValueError("the scene reaches the camera: raise distance or lower the heights.")
    p = -(distance / focal) * scene.gx / depth  # ∂ log z / ∂u
    q = -(distance / focal) * scene.gy / depth
    v, u = np.mgrid[0 : depth.shape[0], 0 : depth.shape[1]].astype(np.float64)
    n = np.stack([camera.fx * p, camera.fy * q, -(1 + (u - camera.cx) * p + (v - camera.cy) * q)], axis=-1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    if scene.mask is not None:
        n[~scene.mask] = np.nan
    return depth, n
