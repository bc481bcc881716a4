"""The first call of `Consistent`, compilation included: eager (the last pass compiled only where a
map needs it) against one program under `jax.jit` (the pass compiled in, behind a conditional).

    python benchmarks/first_call.py      # printed, and results/first_call/first_call.md

Each time is a fresh process's first `reconstruct(codes, disc, "consistent")` on NumPy codes, as a
user makes it (the persistent compilation cache off), and the same call wrapped in `jax.jit`, which
compiles the loop and the pass as one program. The ratio is eager over jitted, measured in the same
run; below 1 is the compile time the eager call saves. Float32, 8-bit codes.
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

RESULTS = HERE / "results" / "first_call"
REPEATS = 3

#: (surface, shape, scheme, boundary, rounding). In float32 the loop reaches the share on the first
#: (no pass) and leaves the other two short (the pass runs: the second program is compiled).
MAPS = (
    ("sinusoid", (20, 24), "centred", "wrap", "truncate"),
    ("sinusoid", (20, 24), "one-sided", "free", "truncate"),
    ("cone", (40, 40), "centred", "extrapolate", "round"),
)

_CALL = r"""
import json, sys, time
import numpy as np
import heightrecon as hr
surface, shape, scheme, boundary, rounding, traced = json.loads(sys.argv[1])
truth = np.asarray(getattr(hr.surfaces, surface)(tuple(shape)), np.float64)
truth = (truth - truth.min()) / (truth.max() - truth.min())
disc = hr.Discretization(scheme, boundary, 4.0, left_handed=True, y_axis="up")
codes = np.asarray(hr.encode(hr.normals_from_height(truth, disc), rounding=rounding))
import jax
call = lambda c: hr.reconstruct(c, disc, "consistent", rounding=rounding)
if traced:
    call = jax.jit(call)
start = time.perf_counter()
result = call(codes)
result.height.block_until_ready()
print(json.dumps([time.perf_counter() - start, float(result.reencoded)]))
"""


def first_call(case, traced: bool) -> tuple[float, float]:
    """The best of `REPEATS` fresh processes' first call, and the share it re-encodes."""
    runs = []
    for _ in range(REPEATS):
        done = subprocess.run(
            [sys.executable, "-c", _CALL, json.dumps([*case, traced])],
            capture_output=True,
            text=True,
            check=True,
            env={**os.environ, "HEIGHTRECON_CACHE_DIR": "off"},
        )
        runs.append(json.loads(done.stdout.strip().splitlines()[-1]))
    return min(runs)


def main() -> None:
    rows = []
    for case in MAPS:
        eager, eager_share = first_call(case, traced=False)
        jitted, jitted_share = first_call(case, traced=True)
        surface, shape, scheme, boundary, rounding = case
        rows.append(
            {
                "map": f"{surface} {shape[0]}x{shape[1]}, {scheme}/{boundary}, 8-bit {rounding}",
                "eager_seconds": eager,
                "jit_seconds": jitted,
                "ratio": eager / jitted,
                "reencoded": eager_share,
                "same_share": eager_share == jitted_share,
            }
        )
        print(rows[-1])
    headers = ["map", "eager first call (s)", "jax.jit first call (s)", "eager / jit", "re-encodes", "same share"]
    body = [
        [
            r["map"],
            f"{r['eager_seconds']:.2f}",
            f"{r['jit_seconds']:.2f}",
            f"{r['ratio']:.2f}",
            f"{r['reencoded']:.4f}",
            "yes" if r["same_share"] else "no",
        ]
        for r in rows
    ]
    caption = (
        f"The first call of Consistent in a fresh process (best of {REPEATS}), compilation included, float32: "
        "eager against the same call under jax.jit (one program, the last pass compiled in)."
    )
    print(write_results(RESULTS, "first_call", rows, caption, headers, body))


if __name__ == "__main__":
    main()
