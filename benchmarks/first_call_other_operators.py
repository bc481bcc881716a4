"""The first call on a map made with an operator other tools use (Sobel, Scharr, Prewitt), against
a later call in the same process.

    python benchmarks/first_call_other_operators.py   # printed, and results/first_call_other_operators/

Each row is a fresh process (the persistent compilation cache off) that makes the 8-bit codes of
the Gaussian bumps and calls ``reconstruct(codes, disc)`` on them twice, as a user would: the first
call sets up the rule's null space on the host, compiles and solves; the second is the solve
alone. Their ratio is measured in the same run. Float32, default method (FFT under wrap-around,
CG otherwise).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from tables import write_results  # noqa: E402

RESULTS = HERE / "results" / "first_call_other_operators"
SIZES = (512, 1024, 2048, 4096)
RULES = (("sobel", "free"), ("sobel", "wrap"), ("scharr", "free"), ("prewitt", "free"))

_CALL = r"""
import json, sys, time
import numpy as np
import heightrecon as hr
scheme, boundary, n = json.loads(sys.argv[1])
disc = hr.Discretization(scheme, boundary, n / 8)
codes = np.asarray(hr.encode(hr.normals_from_height(hr.surfaces.gaussian_bumps((n, n)), disc)))
times = []
for _ in range(2):
    start = time.perf_counter()
    result = hr.reconstruct(codes, disc)
    result.height.block_until_ready()
    times.append(time.perf_counter() - start)
print(json.dumps([*times, result.method, hr.null_space(disc, (n, n)).dimension]))
"""


def calls(scheme: str, boundary: str, n: int) -> list:
    done = subprocess.run(
        [sys.executable, "-c", _CALL, json.dumps([scheme, boundary, n])],
        capture_output=True,
        text=True,
        check=True,
        env={**os.environ, "HEIGHTRECON_CACHE_DIR": "off"},
    )
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    rows = []
    for n in SIZES:
        for scheme, boundary in RULES:
            first, later, method, dimension = calls(scheme, boundary, n)
            rows.append(
                {
                    "rule": f"{scheme}/{boundary}",
                    "size": n,
                    "method": method,
                    "null_space_dimension": dimension,
                    "first_seconds": first,
                    "later_seconds": later,
                    "ratio": first / later,
                }
            )
            print(rows[-1], flush=True)
    headers = ["rule", "size", "method", "free constants", "first call (s)", "later call (s)", "first / later"]
    body = [
        [
            r["rule"],
            f"{r['size']}²",
            r["method"],
            str(r["null_space_dimension"]),
            f"{r['first_seconds']:.2f}",
            f"{r['later_seconds']:.3f}",
            f"{r['ratio']:.0f}",
        ]
        for r in rows
    ]
    caption = (
        "The first call of reconstruct on 8-bit codes of an operator other tools use, in a fresh process "
        "(host set-up of the null space, compilation, solve), against a later call in the same process, float32."
    )
    print(write_results(RESULTS, "first_call_other_operators", rows, caption, headers, body))


if __name__ == "__main__":
    main()
