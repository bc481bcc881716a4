"""The identification suite's large smooth maps: how many `identify` misses, and whether their
bytes can tell the maker's operator from the identified one.

    python benchmarks/identify_large.py            # 256×200, 8 misses asked: results/identify/large/
    python benchmarks/identify_large.py --sample 4 --out DIR

The full grid of `identify.py` is right on all four settings of 87 % of its maps, and its misses
are smooth 8-bit maps at 256×200 and 512², whose byte study it leaves out (hours there). This
runs that grid's cells (every maker and boundary, the balanced conventions and encodings of the
quick mode) on its smooth analytic surfaces at 256×200, and the byte study of `identify.py`
(`explained_study`: `Consistent` in float64 under each operator, every pixel asked, at most
`identify.EXPLAIN_STEPS` steps) on a sample of its misses drawn with a fixed seed: about a minute
and a half per miss on two cores.
"""

from __future__ import annotations

import argparse
import random
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import identify  # noqa: E402
import numpy as np  # noqa: E402

SURFACES = ("sinusoid", "gaussian-bumps", "peaks")
SHAPE = (256, 200)
SEED = 0


def summary_table(rows: list[dict]) -> identify.Table:
    """Per bit depth: the maps, those right on all four settings, those whose scheme or boundary
    is missed, and the highest scheme confidence of a miss."""
    headers = ["bits", "maps", "all four right", "scheme or boundary missed", "highest scheme confidence of a miss"]
    out = []
    for bits in sorted({r["bits"] for r in rows}):
        these = [r for r in rows if r["bits"] == bits]
        misses = [r for r in these if not (r["right_scheme"] and r["right_boundary"])]
        top = max((r["conf_scheme"] for r in misses), default="")
        out.append([bits, len(these), sum(r["right_all"] for r in these), len(misses), top])
    return headers, out


def explained_sentence(explained: list[dict]) -> str:
    every = sum(r["identified_explains_all"] for r in explained)
    at_least = sum(r["reencoded_identified"] >= r["reencoded_true"] for r in explained)
    return (
        f"Of {len(explained)} misses asked, the identified operator gives back every byte of {every}, "
        f"and at least the maker's operator's share of bytes of {at_least}.\n"
    )


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sample", type=int, default=8, help="misses whose bytes are studied (default 8)")
    parser.add_argument("--out", type=Path, help="results folder (default results/identify/large)")
    args = parser.parse_args(argv)
    if args.sample < 0:
        parser.error("--sample must be 0 or more")
    out = (args.out or HERE / "results" / "identify" / "large").resolve()
    out.mkdir(parents=True, exist_ok=True)

    plan = identify.Plan(SURFACES, (SHAPE,), True, (), SHAPE, (), 0)
    names = list(SURFACES)
    normals = identify.Normals({SHAPE: np.stack([identify.load_surface(name, SHAPE) for name in names])})
    start = time.perf_counter()
    rows = identify.grid(plan, normals, names)
    print(f"grid: {len(rows)} maps in {time.perf_counter() - start:.0f} s", flush=True)
    misses = [r for r in rows if not (r["right_scheme"] and r["right_boundary"])]
    sample = random.Random(SEED).sample(misses, min(args.sample, len(misses)))
    start = time.perf_counter()
    explained = identify.explained_study(sample, normals, names)
    print(f"byte study: {len(explained)} misses in {time.perf_counter() - start:.0f} s", flush=True)

    tables = {
        "identify_large_summary": summary_table(rows),
        "identify_large_explained": identify.explained_table(explained),
    }
    identify.write_csv(out / "identify.csv", rows)
    identify.write_csv(out / "explained.csv", explained)
    document = [f"# identify, large smooth maps ({SHAPE[0]}x{SHAPE[1]}): {len(rows)} maps\n"]
    for name, table in tables.items():
        identify.write_table(out, name, table)
        document.append(identify.markdown(table))
    document.append(explained_sentence(explained))
    text = "\n".join(document)
    (out / "tables.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
