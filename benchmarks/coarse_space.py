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

the right-hand side being that of the ledge's heights (a hill and the jump). Preconditioners:

- ``transform``: the exact DCT inverse of the unweighted problem, as `CG` applies it;
- ``blocks``: that, plus the exact solve on the span of the indicators of b × b blocks (an additive
  two-level preconditioner, ``M + P (Pᵀ A P)⁺ Pᵀ``);
- ``cut blocks``: the same, with each block split into the parts its strong equations (weight
  above 0.1) connect, so that no coarse function spans a cut.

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

import heightrecon as hr
from heightrecon import surfaces

RESULTS = Path(__file__).parent / "results" / "coarse_space"
RTOL = 1e-5
STRONG = 0.1


def _difference(m: int) -> sparse.csr_matrix:
    return sparse.diags([-np.ones(m - 1), np.ones(m - 1)], [0, 1], shape=(m - 1, m)).tocsr()


def cut_weights(scene: str, n: int, floor: float) -> tuple[np.ndarray, np.ndarray]:
    """Equation weights ``(wx (n, n−1), wy (n−1, n))``: 1, and twice `floor` across the cut."""
    wx, wy = np.ones((n, n - 1)), np.ones((n - 1, n))
    wx[: int(0.3 * n), n // 2 - 1] = 2 * floor
    if scene == "two cuts":
        wy[int(0.7 * n), : int(0.3 * n)] = 2 * floor
    return wx, wy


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
    lines = [
        "| scene | size | block | floor | transform | blocks | cut blocks | cut blocks' dimension |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['scene']} | {r['size']}² | {r['block']} | {r['floor']:.2g} | {r['transform']} | {r['blocks']} "
            f"| {r['cut blocks']} | {r['cut blocks dimension']} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str]) -> None:
    plan = [(256, 16)] if "--quick" in argv else [(256, 16), (512, 32), (1024, 32), (1024, 64)]
    rows = [study(n, block, scene) for n, block in plan for scene in ("ledge", "two cuts")]
    print(table(rows))
    if "--quick" not in argv:
        RESULTS.mkdir(parents=True, exist_ok=True)
        (RESULTS / "coarse_space.json").write_text(json.dumps(rows, indent=1))
        (RESULTS / "coarse_space.md").write_text(table(rows))


if __name__ == "__main__":
    main(sys.argv[1:])
