"""The normal-integration survey toolbox's own code against least squares, `heightrecon.Bilateral`
and the robust method, on the orthographic scenes of `jumps.py`.

    python benchmarks/survey_baseline.py PATH/normal_integration [--size 128] [--lambda 1e-9]

The toolbox (Quéau, Durou & Aujol, "Normal integration: a survey", 2018) is MATLAB code, not part
of this project and not shipped with it: give the path of a checkout (its ``Toolbox`` folder, or
the folder above it), and have GNU Octave on the path (``octave-cli``; the toolbox's
``make_gradient`` calls ``padarray``, which plain Octave lacks, so a constant-padding stand-in is
put on the path when no image package provides it). Three of its functions are called as its
discontinuity demo calls them: ``smooth_integration`` (least squares, PCG with modified incomplete
Cholesky), then from its result ``tv_integration`` (α = 0.1, tolerance 1e-5, at most 1000
iterations) and ``mumford_shah_integration`` (μ = 45, ε = 0.01, tolerance 1e-5, at most 1000
iterations). All three take the weight λ of a prior towards depth 0: the functions' own default,
1e-9, unless ``--lambda`` gives another (the demo's 1e-6 pulls the lowest mode of a 512² grid, an
eigenvalue of about 4e-5, a few per cent towards 0). Its times are Octave's ``tic``/``toc`` around
each call, file transfer left out; the two discontinuity methods' times include the least-squares
start they are given.

The toolbox reads p = ∂z/∂u (u down the rows) and q = ∂z/∂v (v along the columns), so it is handed
(gy, gx) of the scenes' slopes, y down, with the same noise draws as `jumps.py`; it solves over
the scenes' masks (every pixel where there is none). Results: ``results/jumps/survey/SIZE/``
(``SIZE-lambdaL/`` for another λ) ``survey.json`` and ``survey.md``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import jumps  # noqa: E402

TOOLBOX_FUNCTIONS = ("make_gradient", "smooth_integration", "tv_integration", "mumford_shah_integration")
METHODS = ("least squares", "TV", "Mumford-Shah")

# A constant-value `padarray(A, [r c], value)`, the only form `make_gradient` uses.
PADARRAY = """function B = padarray(A, pad, value)
  if nargin < 3
    value = 0;
  end
  B = value * ones(size(A, 1) + 2 * pad(1), size(A, 2) + 2 * pad(2), class(A));
  B(pad(1) + 1:pad(1) + size(A, 1), pad(2) + 1:pad(2) + size(A, 2)) = A;
end
"""

# One scene: read p, q and the mask (column-major float64), run the three calls, write each
# depth and the seconds each took.
DRIVER = """
rows = {rows}; cols = {cols};
read = @(name) reshape(fread(fopen(fullfile('{work}', name), 'r'), rows * cols, 'double'), rows, cols);
p = read('p.bin'); q = read('q.bin'); mask = read('mask.bin');
fclose('all');
lambda = {weight!r} * mask; z0 = zeros(rows, cols);
t = tic; z_ls = smooth_integration(p, q, mask, lambda, z0, 'pcg', 'ichol'); t_ls = toc(t);
t = tic; z_tv = tv_integration(p, q, mask, lambda, z0, 0.1, 1000, 1e-5, z_ls); t_tv = toc(t) + t_ls;
t = tic; z_ms = mumford_shah_integration(p, q, mask, lambda, z0, 45, 0.01, 1000, 1e-5, z_ls); t_ms = toc(t) + t_ls;
names = {{'ls', 'tv', 'ms'}}; depths = {{z_ls, z_tv, z_ms}};
for i = 1:3
  fid = fopen(fullfile('{work}', [names{{i}} '.bin']), 'w'); fwrite(fid, depths{{i}}, 'double'); fclose(fid);
end
fid = fopen(fullfile('{work}', 'seconds.txt'), 'w'); fprintf(fid, '%.6f %.6f %.6f\\n', t_ls, t_tv, t_ms); fclose(fid);
"""


def toolbox_folder(path: Path) -> Path:
    """The folder holding the toolbox's functions: `path` or its ``Toolbox`` folder."""
    for folder in (path / "Toolbox", path):
        if all((folder / f"{name}.m").is_file() for name in TOOLBOX_FUNCTIONS):
            return folder
    missing = ", ".join(f"{name}.m" for name in TOOLBOX_FUNCTIONS)
    print(f"survey_baseline: {path} does not hold the toolbox's {missing}; give its checkout.", file=sys.stderr)
    raise SystemExit(2)


def octave_program(name: str) -> str:
    program = shutil.which(name)
    if program is None:
        print(f"survey_baseline: {name} is not on the path; install GNU Octave or pass --octave.", file=sys.stderr)
        raise SystemExit(2)
    return program


def run_toolbox(octave: str, toolbox: Path, gx: np.ndarray, gy: np.ndarray, mask: np.ndarray, weight: float):
    """The toolbox's three depths (NaN outside the mask) and their seconds."""
    with tempfile.TemporaryDirectory() as scratch:
        work = Path(scratch)
        (work / "padarray.m").write_text(PADARRAY)
        for name, values in (("p", gy), ("q", gx), ("mask", mask)):
            np.asarray(values, np.float64).ravel(order="F").tofile(work / f"{name}.bin")
        rows, cols = mask.shape
        script = DRIVER.format(rows=rows, cols=cols, work=work.as_posix(), weight=weight)
        # The stand-in padarray goes last on the path, behind any image package that has one.
        setup = f"addpath('{toolbox.as_posix()}'); addpath('{work.as_posix()}', '-end');"
        done = subprocess.run([octave, "--no-gui", "--quiet", "--eval", setup + script], capture_output=True, text=True)
        if done.returncode != 0:
            tail = (done.stderr or done.stdout).strip().splitlines()[-1:]
            print(f"survey_baseline: Octave failed: {' '.join(tail)}", file=sys.stderr)
            raise SystemExit(2)
        seconds = [float(s) for s in (work / "seconds.txt").read_text().split()]
        depths = [np.fromfile(work / f"{name}.bin", np.float64).reshape(cols, rows).T for name in ("ls", "tv", "ms")]
    return depths, seconds


def run(octave: str, toolbox: Path, size: int, weight: float) -> list[dict]:
    def theirs(scene, inside, gx, gy):
        slopes = np.where(inside, gx, 0.0), np.where(inside, gy, 0.0)
        depths, seconds = run_toolbox(octave, toolbox, *slopes, inside, weight)
        return [(f"{label} (toolbox)", d, s) for label, d, s in zip(METHODS, depths, seconds, strict=True)]

    return jumps.beside_a_baseline(size, theirs)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("toolbox", type=Path, help="a checkout of the survey's normal_integration toolbox")
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--lambda", dest="weight", type=float, default=1e-9, help="the prior's weight λ (default 1e-9)")
    parser.add_argument("--octave", default="octave-cli", help="the Octave program (default octave-cli)")
    parser.add_argument("--out", type=Path, help="results folder (default results/jumps/survey/SIZE)")
    args = parser.parse_args(argv)
    if not args.weight >= 0:
        print(f"survey_baseline: --lambda must be at least 0; got {args.weight}.", file=sys.stderr)
        raise SystemExit(2)
    folder = str(args.size) if args.weight == 1e-9 else f"{args.size}-lambda{args.weight:g}"
    args.out = args.out or HERE / "results" / "jumps" / "survey" / folder
    rows = run(octave_program(args.octave), toolbox_folder(args.toolbox), args.size, args.weight)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "survey.json").write_text(
        json.dumps({"size": args.size, "lambda": args.weight, "rows": rows}, indent=1) + "\n"
    )
    (args.out / "survey.md").write_text(jumps.baseline_table(rows))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
