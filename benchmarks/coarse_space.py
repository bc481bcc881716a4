"""A coarse space for the reweighted solves: conjugate-gradient steps of a weighted normal equation
whose weights are cut, under the preconditioner `CG` uses and under two-level ones.

    python benchmarks/coarse_space.py            # 256², 512², 1024²: results/coarse_space/
    python benchmarks/coarse_space.py --quick    # 256² only, printed

The reweighted methods (`heightrecon.Robust`, `heightrecon.Bilateral`) solve one weighted least
squares problem per step, ``min Σ w (D h − g)²``, whose weights fall to the floor
(`Reweighted.weight_floor`) across a jump. The regions on either side are then joined only by
weak equations, and the transform inverse of the unweighted problem, which preconditions every CG
solve, does not see them: the offsets between the regions are the slow modes. This study counts
the steps of the preconditioned CG (SciPy's, in float64, to a relative residual of 1e-5) on the
weighted problem of one-sided differences on a free boundary (the trapezoid rule's solves), with
the weights of a converged step modelled as 1 everywhere but on the equations that cross a cut,
where they are twice the floor:

- ``ledge``: a cut down the middle column from the top row to 0.3 H (`heightrecon.surfaces.ledge`);
- ``two cuts``: that, and a second along the row at 0.7 H from the left edge to 0.3 W;
- ``noisy ledge``: the weights `heightrecon.Robust` gives (Cauchy loss, scale 0.2, each sample's
  weight at least the floor) at the ledge's true heights, from its slopes with the noise of the
  jumps benchmark (0.05): the cut, and weak equations scattered wherever the noise is large;

the right-hand side being that of the ledge's heights (a hill and the jump). Preconditioners:

- ``transform``: the exact DCT inverse of the unweighted problem, as `CG` applies it;
- ``blocks``: that, plus the exact solve on the span of the indicators of b × b blocks (an additive
  two-level preconditioner, ``M + P (Pᵀ A P)⁺ Pᵀ``);
- ``cut blocks``: the same, with each block split into the parts its strong equations (weight
  above 0.1) connect, so that no coarse function spans a cut;
- ``multigrid``: one V-cycle of operator-dependent multigrid (black-box multigrid: Alcouffe,
  Brandt, Dendy & Painter, 1981), two damped Jacobi sweeps (0.8) before and after: coarse points
  at even rows and columns, each fine point interpolated from its coarse neighbours by its
  couplings to them (the stencil collapsed across the line through it, or, between four coarse
  points, from its eight neighbours), Galerkin coarse operators ``Pᵀ A P`` (9-point), the coarsest
  (at most 64 points) solved by pseudo-inverse. A point next to a cut follows the side it is
  joined to, so a cut of any shape stays a cut on every level.

Each row gives the steps of each and the coarse dimension. It is a design study for the 1024²
target of the reweighted methods (`benchmarks/jumps.py`), not a method of the library.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import scipy.fft
import scipy.sparse as sparse
import scipy.sparse.csgraph as csgraph
import scipy.sparse.linalg as sparse_linalg
from tables import markdown

import heightrecon as hr
from heightrecon import surfaces

RESULTS = Path(__file__).parent / "results" / "coarse_space"
RTOL = 1e-5
STRONG = 0.1


def _difference(m: int) -> sparse.csr_matrix:
    return sparse.diags([-np.ones(m - 1), np.ones(m - 1)], [0, 1], shape=(m - 1, m)).tocsr()


def cut_weights(scene: str, n: int, floor: float) -> tuple[np.ndarray, np.ndarray]:
    """Equation weights ``(wx (n, n−1), wy (n−1, n))`` of `scene`: 1, and twice `floor` across the
    cut; those of `robust_weights` for the noisy ledge."""
    wx, wy = np.ones((n, n - 1)), np.ones((n - 1, n))
    wx[: int(0.3 * n), n // 2 - 1] = 2 * floor
    if scene == "two cuts":
        wy[int(0.7 * n), : int(0.3 * n)] = 2 * floor
    if scene == "noisy ledge":
        return robust_weights(n, floor)
    return wx, wy


def robust_weights(n: int, floor: float, noise: float = 0.05, scale: float = 0.2) -> tuple[np.ndarray, np.ndarray]:
    """The equation weights of `heightrecon.Robust`'s step at the ledge's true heights: each
    equation's two samples weighted by half the Cauchy weight of their residuals, each at least
    `floor`, and summed."""
    ledge = surfaces.ledge((n, n))
    rng = np.random.default_rng(0)
    gx = ledge.gx + noise * rng.standard_normal(ledge.gx.shape)
    gy = ledge.gy + noise * rng.standard_normal(ledge.gy.shape)

    def weights(d, first, second):
        def side(r):
            return np.maximum(0.5 / (1 + (r / scale) ** 2), floor)

        return side(d - first) + side(d - second)

    h = ledge.height
    return (
        weights(np.diff(h, axis=1), gx[:, :-1], gx[:, 1:]),
        weights(np.diff(h, axis=0), gy[:-1, :], gy[1:, :]),
    )


def _stencil(a: sparse.csr_matrix, n: int, m: int) -> np.ndarray:
    """The 9-point stencil ``(3, 3, n, m)`` of a matrix on an ``n × m`` grid (row-major points)."""
    index = np.arange(n * m).reshape(n, m)
    i, j = np.indices((n, m))
    stencil = np.zeros((3, 3, n, m))
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            ii, jj = i + dy, j + dx
            inside = (ii >= 0) & (ii < n) & (jj >= 0) & (jj < m)
            stencil[dy + 1, dx + 1][inside] = np.asarray(a[index[inside], index[ii[inside], jj[inside]]]).ravel()
    return stencil


def _normalized(*parts: np.ndarray) -> list[np.ndarray]:
    parts = tuple(np.maximum(p, 0) for p in parts)
    total = sum(parts)
    return [np.divide(p, total, out=np.zeros_like(p), where=total > 0) for p in parts]


def _interpolation(a: sparse.csr_matrix, n: int, m: int) -> tuple[sparse.csr_matrix, int, int]:
    """Black-box multigrid's interpolation ``P`` from the points of even row and column."""
    off = -_stencil(a, n, m)
    nc, mc = (n + 1) // 2, (m + 1) // 2
    fine = np.arange(n * m).reshape(n, m)
    coarse = np.arange(nc * mc).reshape(nc, mc)
    rows, columns, values = [fine[0::2, 0::2].ravel()], [coarse.ravel()], [np.ones(nc * mc)]

    def add(points, targets, weights, exists):
        rows.append(points[exists])
        columns.append(targets[exists])
        values.append(weights[exists])

    # Between two coarse points of a row: by the couplings to the columns either side.
    west, east = _normalized(off[:, 0, 0::2, 1::2].sum(0), off[:, 2, 0::2, 1::2].sum(0))
    points, left = fine[0::2, 1::2], coarse[:, : m // 2]
    right = np.pad(coarse, ((0, 0), (0, 1)), constant_values=-1)[:, 1 : m // 2 + 1]
    add(points, left, west, np.ones_like(points, bool))
    add(points, np.maximum(right, 0), east, right >= 0)
    # Between two coarse points of a column: by the couplings to the rows either side.
    south, north = _normalized(off[0, :, 1::2, 0::2].sum(0), off[2, :, 1::2, 0::2].sum(0))
    points, below = fine[1::2, 0::2], coarse[: n // 2, :]
    above = np.pad(coarse, ((0, 1), (0, 0)), constant_values=-1)[1 : n // 2 + 1, :]
    add(points, below, south, np.ones_like(points, bool))
    add(points, np.maximum(above, 0), north, above >= 0)
    edges = sparse.csr_matrix(
        (np.concatenate(values), (np.concatenate(rows), np.concatenate(columns))), shape=(n * m, nc * mc)
    )
    # Between four: the mean of its eight neighbours' values, weighted by its couplings to them.
    centres = fine[1::2, 1::2]
    neighbours = [(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if (dy, dx) != (0, 0)]
    weights = _normalized(*(off[dy + 1, dx + 1, 1::2, 1::2] for dy, dx in neighbours))
    padded = np.pad(fine, 1, constant_values=-1)
    r, c, v = [], [], []
    for (dy, dx), w in zip(neighbours, weights, strict=True):
        target = padded[2 + dy : 2 + dy + 2 * (n // 2) : 2, 2 + dx : 2 + dx + 2 * (m // 2) : 2]
        exists = target >= 0
        r.append(centres[exists])
        c.append(target[exists])
        v.append(w[exists])
    spread = sparse.csr_matrix((np.concatenate(v), (np.concatenate(r), np.concatenate(c))), shape=(n * m, n * m))
    return (edges + spread @ edges).tocsr(), nc, mc


def multigrid(a: sparse.csr_matrix, n: int, m: int, sweeps: int = 2, damping: float = 0.8):
    """One V-cycle of black-box multigrid for ``a`` on an ``n × m`` grid, as a function."""
    levels = []
    while n * m > 64:
        p, nc, mc = _interpolation(a, n, m)
        levels.append((a, 1 / a.diagonal(), p))
        a, n, m = (p.T @ a @ p).tocsr(), nc, mc
    coarsest = np.linalg.pinv(a.toarray(), hermitian=True)

    def cycle(depth, rhs):
        if depth == len(levels):
            return coarsest @ rhs
        a, inverse_diagonal, p = levels[depth]
        x = np.zeros_like(rhs)
        for _ in range(sweeps):
            x = x + damping * inverse_diagonal * (rhs - a @ x)
        x = x + p @ cycle(depth + 1, p.T @ (rhs - a @ x))
        for _ in range(sweeps):
            x = x + damping * inverse_diagonal * (rhs - a @ x)
        return x

    return lambda r: cycle(0, r)


class _StepCounter:
    """A CG callback that counts its calls (one per step)."""

    def __init__(self):
        self.steps = 0

    def __call__(self, _):
        self.steps += 1


def study(n: int, block: int, scene: str) -> dict:
    floor = hr.Robust().weight_floor((n, n))
    eye = sparse.identity(n, format="csr")
    dx, dy = sparse.kron(eye, _difference(n)).tocsr(), sparse.kron(_difference(n), eye).tocsr()
    wx, wy = cut_weights(scene, n, floor)
    a = (dx.T @ sparse.diags(wx.ravel()) @ dx + dy.T @ sparse.diags(wy.ravel()) @ dy).tocsr()
    rhs = a @ surfaces.ledge((n, n)).height.ravel()

    e = 4 * np.sin(np.pi * np.arange(n) / (2 * n)) ** 2
    symbol = e[:, None] + e[None, :]
    symbol[0, 0] = np.inf  # the constant: the gauge's

    def transform(r):
        return scipy.fft.idctn(scipy.fft.dctn(r.reshape(n, n), norm="ortho") / symbol, norm="ortho").ravel()

    blocks = np.arange(n) // block
    block_of = (blocks[:, None] * (n // block) + blocks[None, :]).ravel()
    index = np.arange(n * n).reshape(n, n)
    inside_x = (wx > STRONG) & (blocks[None, :-1] == blocks[None, 1:])
    inside_y = (wy > STRONG) & (blocks[:-1, None] == blocks[1:, None])
    joined = sparse.csr_matrix(
        (
            np.ones(int(inside_x.sum() + inside_y.sum())),
            (
                np.concatenate([index[:, :-1][inside_x], index[:-1, :][inside_y]]),
                np.concatenate([index[:, 1:][inside_x], index[1:, :][inside_y]]),
            ),
        ),
        shape=(n * n, n * n),
    )
    _, part_of = csgraph.connected_components(joined, directed=False)

    def two_level(labels):
        p = sparse.csr_matrix((np.ones(n * n), (np.arange(n * n), labels)), shape=(n * n, int(labels.max()) + 1))
        coarse = np.linalg.pinv((p.T @ a @ p).toarray(), hermitian=True)
        return (lambda r: transform(r) + p @ (coarse @ (p.T @ r))), p.shape[1]

    row = {"size": n, "block": block, "scene": scene, "floor": floor}
    for name, (apply, dimension) in (
        ("transform", (transform, 0)),
        ("blocks", two_level(block_of)),
        ("cut blocks", two_level(part_of)),
        ("multigrid", (multigrid(a, n, n), 0)),
    ):
        counter = _StepCounter()
        preconditioner = sparse_linalg.LinearOperator(a.shape, apply)
        _, info = sparse_linalg.cg(a, rhs, rtol=RTOL, maxiter=5000, M=preconditioner, callback=counter)
        steps = counter.steps
        row[name] = steps if info == 0 else None
        row[f"{name} dimension"] = dimension
        print(f"  {scene:<8} {n:>5}²  b={block:<3} {name:<11} {steps:>5} steps  (coarse {dimension})", flush=True)
    return row


def table(rows: list[dict]) -> str:
    headers = [
        "scene",
        "size",
        "block",
        "floor",
        "transform",
        "blocks",
        "cut blocks",
        "cut blocks' dimension",
        "multigrid",
    ]
    cells = [
        [
            r["scene"],
            f"{r['size']}²",
            r["block"],
            f"{r['floor']:.2g}",
            r["transform"],
            r["blocks"],
            r["cut blocks"],
            r["cut blocks dimension"],
            r["multigrid"],
        ]
        for r in rows
    ]
    return markdown(headers, cells) + "\n"


def main(argv: list[str]) -> None:
    plan = [(256, 16)] if "--quick" in argv else [(256, 16), (512, 32), (1024, 32), (1024, 64)]
    rows = [study(n, block, scene) for n, block in plan for scene in ("ledge", "two cuts", "noisy ledge")]
    print(table(rows))
    if "--quick" not in argv:
        RESULTS.mkdir(parents=True, exist_ok=True)
        (RESULTS / "coarse_space.json").write_text(json.dumps(rows, indent=1))
        (RESULTS / "coarse_space.md").write_text(table(rows))


if __name__ == "__main__":
    main(sys.argv[1:])
