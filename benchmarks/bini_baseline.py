"""Bilateral normal integration's own code against `heightrecon.Bilateral` and the robust method,
on the orthographic scenes of `jumps.py`.

    python benchmarks/bini_baseline.py PATH/bilateral_normal_integration_numpy.py [--size 128]

BiNI's code (Cao et al., ECCV 2022) is not part of this project and is not shipped with it: give
the path of a copy of its NumPy module (its `bilateral_normal_integration` function is called with
its defaults, k = 2; the `pyvista` mesh it also builds needs that package, or a stand-in module of
that name). Each orthographic scene of `jumps.py` (clean and with slope noise 0.05, the same draws)
is handed to it as the normal map its code reads, ``(gx, −gy, 1)`` normalized, whose orientation
was checked on the hill. With SciPy 1.14 or later, its ``cg(..., tol=cg_tol)`` call must read
``rtol=cg_tol`` (the keyword was renamed). Results: ``results/jumps/bini/SIZE/bini.json`` and
``bini.md``.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
import time
import types
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import jumps  # noqa: E402


def load_bini(path: Path):
    """BiNI's module from `path`; a stand-in `pyvista` where that package is not installed (its
    mesh is not used here)."""
    if importlib.util.find_spec("pyvista") is None:
        sys.modules["pyvista"] = types.SimpleNamespace(PolyData=lambda *args, **kwargs: None)
    spec = importlib.util.spec_from_file_location("bini", path) if path.is_file() else None
    if spec is None or spec.loader is None:
        print(f"bini_baseline: {path} is not a Python file; give a copy of BiNI's NumPy module.", file=sys.stderr)
        raise SystemExit(2)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    if not hasattr(module, "bilateral_normal_integration"):
        print(f"bini_baseline: {path} has no bilateral_normal_integration function.", file=sys.stderr)
        raise SystemExit(2)
    return module


def bini_normal_map(gx: np.ndarray, gy: np.ndarray) -> np.ndarray:
    """Slopes (y down) as the normal map BiNI's code reads."""
    n = np.stack([gx, -gy, np.ones_like(gx)], axis=-1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def run(bini, size: int) -> list[dict]:
    def theirs(scene, inside, gx, gy):
        start = time.perf_counter()
        masked = np.where(inside, gx, 0.0), np.where(inside, gy, 0.0)
        depth, *_ = bini.bilateral_normal_integration(bini_normal_map(*masked), inside, k=2)
        return [("BiNI (its code)", np.asarray(depth, np.float64), time.perf_counter() - start)]

    return jumps.beside_a_baseline(size, theirs)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("bini", type=Path, help="a copy of BiNI's bilateral_normal_integration_numpy.py")
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--out", type=Path, help="results folder (default results/jumps/bini/SIZE)")
    args = parser.parse_args(argv)
    args.out = args.out or HERE / "results" / "jumps" / "bini" / str(args.size)
    rows = run(load_bini(args.bini), args.size)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bini.json").write_text(json.dumps({"size": args.size, "rows": rows}, indent=1) + "\n")
    (args.out / "bini.md").write_text(jumps.baseline_table(rows))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
