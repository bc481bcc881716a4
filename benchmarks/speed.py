"""Speed suite, float32: solve time against a bare FFT pair, growth with size, compile time,
gradient cost and peak memory.

- ``ratios``: each solve's time over a bare ``rfft2`` + ``irfft2`` pair of the same size, in one
  process (FFT and DCT at every size of the plan, the FFT also from the 8-bit codes themselves, CG
  on a masked map and on the linear extrapolation rule at the smallest), and ``jax.grad`` of the
  FFT solve over its forward time; with each, the minor page faults of one call and of its
  baseline. Rows ending ``-eager`` are the call users make (eager, on NumPy maps); for DCT and CG
  their target is on their time over the jitted row's (``over_jitted``).
- ``sizes``: time of each method from 256² up, with the exponent ``α`` of ``t ∝ n^α`` (``n`` pixels)
  fitted by least squares on the log-log points of the largest sizes. A method stops growing once
  one solve passes `Plan.budget` seconds, and CG at `Plan.cg_growth_limit`.
- ``compile``: first call minus a later call, in a fresh process per method.
- ``memory``: peak resident memory (``VmHWM``, the high-water mark of its own address space) of a
  child process that makes one map and solves it with the FFT method.

Times are the best of `Plan.repeats` calls of a jitted function, after one call to compile; a ratio's
two functions are called alternately, so that both see the same load of a shared machine, for at
least `Plan.repeats` rounds and about `PAIR_BUDGET` seconds (millisecond solves get many rounds) in
each of `PASSES` passes through the table.
Targets are printed next to the ratios, never asserted. On a virtual machine the share of CPU time
the hypervisor took (steal, from ``/proc/stat``) during the ratios and the growth study is recorded
beside them.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import resource
import subprocess
import sys
import time
import typing
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import heightrecon as hr
from heightrecon._reconstruct import METHODS
from heightrecon.baselines import frankot_chellappa, pixel_gradients, simchony

SEED = hr.seed_example()
_disc = lambda scheme, boundary: hr.Discretization(scheme, boundary, 4.0, left_handed=True, y_axis="up")  # noqa: E731

#: The discretization each method is timed on: its home rule (the seed's where it applies).
HOME = {
    "telescoping": SEED,
    "fft": SEED,
    "dct": _disc("one-sided", "free"),
    "cg": _disc("centred", "extrapolate"),
    "frankot-chellappa": SEED,
    "simchony": SEED,
}
TARGETS = {
    "memory-codes": 4.0,
    "memory-normals": 6.0,
    "memory-16384-codes-gib": 8.0,
    "fft-codes-eager": 1.3,
    "fft-normals-eager": 1.3,
    # eager over jitted, for the other methods
    "dct-eager": 1.1,
    "cg-masked-eager": 1.1,
    "cg-extrapolate-eager": 1.1,
    "command-line": 1.5,
    "fft": 1.5,
    "dct": 3.0,
    "cg-masked": 40.0,
    "cg-extrapolate": 40.0,
    "grad-fft": 3.0,
    "compile": 2.0,
}


@dataclasses.dataclass(frozen=True)
class Plan:
    ratio_sizes: tuple[int, ...]
    cg_size: int
    growth_sizes: tuple[int, ...]
    compile_size: int
    memory_sizes: tuple[int, ...]
    repeats: int
    budget: float
    cg_growth_limit: int  # the largest CG solve of the growth study
    command_sizes: tuple[int, ...] = ()  # maps `heightrecon height` is timed on, against FLOOR


PLANS = {
    "quick": Plan((512, 1024), 512, (256, 512, 1024), 256, (2048,), 3, 20.0, 1024, (1024,)),
    "full": Plan(
        ratio_sizes=(1024, 2048, 4096, 8192),
        cg_size=1024,
        growth_sizes=(256, 512, 1024, 2048, 4096, 8192),
        compile_size=1024,
        memory_sizes=(8192, 16384),
        repeats=5,
        budget=120.0,
        cg_growth_limit=8192,
        command_sizes=(2048, 4096),
    ),
}

#: The floor of `heightrecon height`: a script that imports JAX, reads the PNG with OpenImageIO,
#: runs one FFT pair on a channel and writes a 16-bit PNG. The pair divides by a Poisson-like
#: symbol, so that what it writes is a smooth field like a height, whose PNG costs what a height's
#: does (a copy of the 8-bit channel compresses, and writes, several times faster).
FLOOR = """
import sys, numpy as np, jax, jax.numpy as jnp, OpenImageIO as oiio
source = oiio.ImageInput.open(sys.argv[1]); pixels = source.read_image(format="uint8"); source.close()
x = jnp.asarray(pixels[..., 0], jnp.float32)
k2 = jnp.fft.fftfreq(x.shape[0])[:, None] ** 2 + jnp.fft.rfftfreq(x.shape[1])[None, :] ** 2
h = np.asarray(jax.jit(lambda x: jnp.fft.irfft2(jnp.fft.rfft2(x) / (1e-4 + k2), s=x.shape))(x))
codes = np.round((h - h.min()) / (np.ptp(h) or 1) * 65535).astype(np.uint16)
out = oiio.ImageOutput.create(sys.argv[2])
out.open(sys.argv[2], oiio.ImageSpec(codes.shape[1], codes.shape[0], 1, "uint16")); out.write_image(codes); out.close()
"""

#: The floor as first written: the pair returns the channel itself, whose 256 levels compress, and
#: write, several times faster than a height's 16 bits.
FLOOR_COPY = """
import sys, numpy as np, jax, jax.numpy as jnp, OpenImageIO as oiio
source = oiio.ImageInput.open(sys.argv[1]); pixels = source.read_image(format="uint8"); source.close()
x = jnp.asarray(pixels[..., 0], jnp.float32)
h = np.asarray(jax.jit(lambda x: jnp.fft.irfft2(jnp.fft.rfft2(x), s=x.shape))(x))
codes = np.round((h - h.min()) / (np.ptp(h) or 1) * 65535).astype(np.uint16)
out = oiio.ImageOutput.create(sys.argv[2])
out.open(sys.argv[2], oiio.ImageSpec(codes.shape[1], codes.shape[0], 1, "uint16")); out.write_image(codes); out.close()
"""


def command_map(size: int) -> np.ndarray:
    """An 8-bit map of the seed's rule with detail at every size (bricks of 32 × 128 pixels), so
    that the command line identifies its rule as a user's map would let it."""
    height = np.asarray(hr.surfaces.bricks((size, size), rows=size // 32, columns=size // 128), np.float32)
    seed = hr.conventions.as_convention("seed")
    return np.asarray(hr.encode(seed.axes_to_channels(np.asarray(hr.normals_from_height(height, SEED)))))


def command_line(plan: Plan, echo, rounds: int = 2) -> list[dict]:
    """`heightrecon height` on an 8-bit PNG (`command_map`) as a fresh process, against the `FLOOR`
    script on the same file, alternating. The command's first run starts with an empty
    compilation cache (``HEIGHTRECON_CACHE_DIR``, a temporary folder); the later ones load what it
    compiled, as a user's later runs do. The floor's time is its best of `rounds`."""
    import tempfile

    from heightrecon import io

    rows = []
    command = [sys.executable, "-m", "heightrecon.cli", "height"]
    for size in plan.command_sizes:
        with tempfile.TemporaryDirectory() as folder:
            path = Path(folder) / "map.png"
            io.write_image(path, command_map(size))
            env = {**os.environ, "HEIGHTRECON_CACHE_DIR": str(Path(folder) / "cache")}
            env.pop("JAX_COMPILATION_CACHE_DIR", None)
            times: dict[str, list[float]] = {"command": [], "floor": [], "copy": []}
            for k in range(rounds + 1):
                for label, argv in (
                    ("command", [*command, str(path), "-o", str(Path(folder) / f"h{k}.png")]),
                    ("floor", [sys.executable, "-c", FLOOR, str(path), str(Path(folder) / f"f{k}.png")]),
                    ("copy", [sys.executable, "-c", FLOOR_COPY, str(path), str(Path(folder) / f"c{k}.png")]),
                ):
                    if label != "command" and k == rounds:
                        continue
                    start = time.perf_counter()
                    subprocess.run(argv, check=True, capture_output=True, env=env)
                    times[label].append(time.perf_counter() - start)
        row = {
            "size": size,
            "cold_seconds": times["command"][0],
            "seconds": min(times["command"][1:]),
            "floor_seconds": min(times["floor"]),
            "copy_floor_seconds": min(times["copy"]),
        }
        row["ratio"] = row["seconds"] / row["floor_seconds"]
        row["cold_ratio"] = row["cold_seconds"] / row["floor_seconds"]
        rows.append(row)
        echo(
            f"  heightrecon height {size:>5}²  {row['seconds']:.2f} s = {row['ratio']:.2f} × floor "
            f"({row['floor_seconds']:.2f} s); first run {row['cold_seconds']:.2f} s = {row['cold_ratio']:.2f} ×; "
            f"channel-copy floor {row['copy_floor_seconds']:.2f} s"
        )
    return rows


def make_codes(size: int, disc: hr.Discretization) -> jax.Array:
    """The 8-bit normal map (truncation rule) of a smooth surface plus bumps, made on the device."""

    @jax.jit
    def make():
        y, x = jnp.meshgrid(
            jnp.arange(size, dtype=jnp.float32) / size, jnp.arange(size, dtype=jnp.float32) / size, indexing="ij"
        )
        h = 0.3 * jnp.sin(2 * jnp.pi * 3 * x) * jnp.cos(2 * jnp.pi * 2 * y) + 0.05 * jnp.sin(
            2 * jnp.pi * 40 * x + 1
        ) * jnp.sin(2 * jnp.pi * 37 * y)
        return hr.encode(hr.normals_from_height(h, disc))

    return jax.block_until_ready(make())


def make_normals(size: int, disc: hr.Discretization) -> jax.Array:
    """`make_codes` decoded to float32 normals (bin centres)."""
    return jax.block_until_ready(hr.decode(make_codes(size, disc)))


def solve_function(method: str, disc: hr.Discretization, mask=None):
    """A jitted ``normals -> height`` for a method name or a baseline."""
    if method == "frankot-chellappa":
        return jax.jit(lambda n: frankot_chellappa(*pixel_gradients(n, disc)))
    if method == "simchony":
        return jax.jit(lambda n: simchony(*pixel_gradients(n, disc)))
    return jax.jit(lambda n: hr.reconstruct(n, disc, method=method, bits=8, mask=mask).height)


def users_array(values) -> np.ndarray:
    """`values` as a user holds a map: in memory NumPy allocated (as a file reader or
    ``numpy.load`` gives it), which is aligned to 16 bytes, not to the 64 that the CPU backend
    reads in place (``numpy.asarray`` of a JAX array would be a view of aligned memory)."""
    return np.array(values)


def method_of(label: str) -> str:
    return label.split("-")[0]


def eager_function(method: str, disc: hr.Discretization, mask=None):
    """`solve_function`'s call as users make it: eager, on NumPy normals."""
    return lambda n: hr.reconstruct(n, disc, method=method, bits=8, mask=mask).height


def fft_gradient(size: int):
    """A jitted ``jax.grad`` of a weighted sum of the FFT solve's height, over the normals."""
    weights = jnp.linspace(0, 1, size * size, dtype=jnp.float32).reshape(size, size)
    return jax.jit(jax.grad(lambda n: jnp.sum(weights * hr.reconstruct(n, SEED, method="fft", bits=8).height)))


def fft_pair():
    return jax.jit(lambda x: jnp.fft.irfft2(jnp.fft.rfft2(x), s=x.shape[-2:]))


def best_time(function, argument, repeats: int) -> float:
    jax.block_until_ready(function(argument))
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(function(argument))
        times.append(time.perf_counter() - start)
    return min(times)


#: Paired timings repeat until they have spent about this many seconds (at least `repeats`
#: rounds, at most 200): millisecond solves need many rounds for a stable best time.
PAIR_BUDGET = 2.0

#: Each ratio's rounds are spread over this many passes through the whole table (each half a
#: minute or more), and the best call of each function over all passes counts: a slow phase of a
#: shared machine (others' load on its cache and memory, which steal does not show) lasting one
#: pass cannot decide a row.
PASSES = 3


class Paired(typing.NamedTuple):
    """Best times of two alternated functions, and the median minor page faults of one call
    (fresh pages the allocator maps: a cost of temporaries that a time alone does not explain)."""

    first: float
    second: float
    first_faults: float
    second_faults: float


def paired_times(first, a, second, b, repeats: int) -> Paired:
    """Best times of two functions called alternately, so both see the same machine load."""
    jax.block_until_ready(first(a))
    start = time.perf_counter()
    jax.block_until_ready(second(b))
    jax.block_until_ready(first(a))
    one_round = time.perf_counter() - start
    rounds = min(200, max(repeats, math.ceil(PAIR_BUDGET / max(one_round, 1e-6))))
    times = ([], [])
    faults = ([], [])
    for _ in range(rounds):
        for k, (function, argument) in enumerate(((first, a), (second, b))):
            faults_before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
            start = time.perf_counter()
            jax.block_until_ready(function(argument))
            times[k].append(time.perf_counter() - start)
            faults[k].append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - faults_before)
    return Paired(min(times[0]), min(times[1]), float(np.median(faults[0])), float(np.median(faults[1])))


def available(method: str, disc, size: int = 8, mask=None) -> bool:
    """Whether `method` accepts `disc` (its `check` raises `ValueError` otherwise)."""
    if method not in METHODS:
        return method in ("frankot-chellappa", "simchony")
    try:
        solve_function(method, disc, mask).trace(jax.ShapeDtypeStruct((size, size, 3), jnp.float32))
    except ValueError:
        return False
    return True


def disk_mask(size: int) -> np.ndarray:
    y, x = np.mgrid[:size, :size]
    return (x - size / 2) ** 2 + (y - size / 2) ** 2 < (0.45 * size) ** 2


def ratios(plan: Plan, echo) -> list[dict]:
    rows, comparisons = [], []
    for size in plan.ratio_sizes:
        normals = make_normals(size, SEED)
        pair_function = fft_pair()
        pair = best_time(pair_function, normals[..., 0], plan.repeats)
        rows.append({"quantity": "rfft2+irfft2", "size": size, "seconds": pair, "ratio": 1.0})
        for label, method, disc, mask in (
            ("fft", "fft", SEED, None),
            ("fft-codes", "fft", SEED, None),
            ("fft-codes-eager", "fft", SEED, None),
            ("fft-normals-eager", "fft", SEED, None),
            ("dct", "dct", HOME["dct"], None),
            ("dct-eager", "dct", HOME["dct"], None),
            ("cg-masked", "cg", SEED, disk_mask(size)),
            ("cg-masked-eager", "cg", SEED, disk_mask(size)),
            ("cg-extrapolate", "cg", HOME["cg"], None),
            ("cg-extrapolate-eager", "cg", HOME["cg"], None),
        ):
            if label.startswith("cg") and size != plan.cg_size:
                continue
            if not available(method, disc, size, mask):
                rows.append({"quantity": label, "size": size, "status": "n/a"})
                continue
            maps = normals if disc is SEED else make_normals(size, disc)
            solve = solve_function(method, disc, mask)
            if label == "fft-codes":
                maps = make_codes(size, disc)
            if label == "fft-codes-eager":  # the call users make: NumPy codes, the default fields
                maps = users_array(make_codes(size, disc))
                solve = lambda c, disc=disc: hr.reconstruct(c, disc).height  # noqa: E731
            if label == "fft-normals-eager":  # NumPy float32 normals, as a script decodes them
                maps = users_array(normals)
                solve = lambda n, disc=disc: hr.reconstruct(n, disc).height  # noqa: E731
            if label.endswith("-eager") and method_of(label) != "fft":  # the jitted row's call, eager on NumPy
                maps = users_array(maps)
                solve = eager_function(method, disc, mask)
            rows.append({"quantity": label, "size": size})
            comparisons.append((rows[-1], pair_function, normals[..., 0], solve, maps))
        if available("fft", SEED):
            rows.append({"quantity": "grad-fft", "size": size})
            comparisons.append((rows[-1], solve_function("fft", SEED), normals, fft_gradient(size), normals))
    runs = [[] for _ in comparisons]
    for k in range(PASSES):
        echo(f"  pass {k + 1} of {PASSES} through the table")
        for (_, first, a, second, b), row_runs in zip(comparisons, runs, strict=True):
            row_runs.append(paired_times(first, a, second, b, plan.repeats))
    for (row, *_), row_runs in zip(comparisons, runs, strict=True):
        base, seconds = min(r.first for r in row_runs), min(r.second for r in row_runs)
        row.update(
            seconds=seconds,
            ratio=seconds / base,
            faults=float(np.median([r.second_faults for r in row_runs])),
            base_faults=float(np.median([r.first_faults for r in row_runs])),
        )
        label, size = row["quantity"], row["size"]
        jitted = next((r for r in rows if r["quantity"] == label.removesuffix("-eager") and r["size"] == size), None)
        if label.endswith("-eager") and jitted is not None and "seconds" in jitted:
            row["over_jitted"] = seconds / jitted["seconds"]
            if method_of(label) != "fft":
                row["target_on"] = "over_jitted"
        if label == "grad-fft":
            echo(f"  grad of fft     {size:>5}²  {seconds:.4f} s  = {seconds / base:.2f} × forward")
        else:
            row["pair_seconds"] = base
            echo(
                f"  {label:<15} {size:>5}²  {seconds:.4f} s  = {seconds / base:.2f} × FFT pair"
                f"  (page faults per call {row['faults']:.0f}, pair {row['base_faults']:.0f})"
                + (f", {row['over_jitted']:.2f} × the jitted call" if "over_jitted" in row else "")
            )
    return rows


def growth(plan: Plan, echo) -> list[dict]:
    rows = []
    for method, disc in HOME.items():
        if not available(method, disc):
            rows.append({"method": method, "size": plan.growth_sizes[0], "status": "n/a"})
            continue
        for size in plan.growth_sizes:
            normals = make_normals(size, disc)
            seconds = best_time(solve_function(method, disc), normals, plan.repeats if size <= 2048 else 1)
            rows.append({"method": method, "size": size, "seconds": seconds})
            echo(f"  {method:<18} {size:>5}²  {seconds:.4f} s")
            del normals
            if seconds > plan.budget or (method == "cg" and size >= plan.cg_growth_limit):
                break
    return rows


def fitted_exponent(points: list[tuple[int, float]], count: int = 3) -> float:
    """``α`` of ``t ∝ n^α`` over the `count` largest sizes (``n`` = pixels)."""
    points = sorted(points)[-count:]
    if len(points) < 2:
        return math.nan
    n = np.log([size * size for size, _ in points])
    t = np.log([seconds for _, seconds in points])
    return float(np.polyfit(n, t, 1)[0])


def _child(argv: list[str], timeout: float, env: dict | None = None) -> dict:
    out = subprocess.run([sys.executable, __file__, *argv], capture_output=True, text=True, timeout=timeout, env=env)
    if out.returncode != 0:
        return {"status": "failed", "note": (out.stderr.strip().splitlines() or ["?"])[-1][:200]}
    return json.loads(out.stdout.strip().splitlines()[-1])


def compile_times(plan: Plan, echo) -> list[dict]:
    rows = []
    for method in HOME:
        if method not in METHODS and method not in ("frankot-chellappa", "simchony"):
            continue
        result = _child(["compile", method, str(plan.compile_size)], timeout=600)
        result.update(method=method, size=plan.compile_size)
        rows.append(result)
        if "compile" in result:
            echo(f"  compile {method:<18} {result['compile']:.2f} s")
    return rows


def memory(plan: Plan, echo) -> list[dict]:
    """Peak memory of `reconstruct` as users call it (eager, NumPy input, the seed's rule, FFT),
    from 8-bit codes and from float32 normals, each in a fresh process: above the process's
    resident memory just before the call, in output images (``H W`` float32)."""
    rows = []
    for size in plan.memory_sizes:
        for kind in ("codes", "normals"):
            result = _child(["memory", str(size), kind], timeout=1800)
            result.update(size=size, input=kind)
            rows.append(result)
            if "first_above" in result:
                out = size * size * 4
                warm = result.get("warm_above")
                total = result.get("warm_total")
                echo(
                    f"  memory {kind:<7} {size:>5}²  first call {result['first_above'] / out:.2f} outputs "
                    f"({result['peak_rss'] / 2**30:.2f} GiB peak), {result['retained'] / out:.2f} left resident; "
                    "later call "
                    + ("?" if warm is None or total is None else f"{warm / out:.2f} more, {total / out:.2f} in all")
                    + f", {result['seconds']:.2f} s"
                )
            else:
                echo(f"  memory {kind:<7} {size:>5}²  {result}")
    return rows


def _compile_child(method: str, size: int) -> dict:
    disc = HOME[method]
    normals = make_normals(size, disc)
    function = solve_function(method, disc)
    start = time.perf_counter()
    jax.block_until_ready(function(normals))
    first = time.perf_counter() - start
    later = best_time(function, normals, 3)
    return {"first_call": first, "later_call": later, "compile": first - later}


def _memory_child(size: int, kind: str) -> dict:
    """The first and a later eager call on a NumPy map (`memory`). The first includes compiling;
    before each the kernel's peak counter is reset (``/proc/self/clear_refs``), so that each peak
    is the call's own, not that of making the map."""
    codes = users_array(make_codes(size, SEED))
    maps = codes if kind == "codes" else users_array(hr.decode(codes))
    del codes
    jax.block_until_ready(jnp.zeros(3))  # the backend up before the baseline
    _reset_peak()  # the peak of making the map is not the call's
    before = _resident()
    start = time.perf_counter()
    height = np.asarray(hr.reconstruct(maps, SEED).height)
    seconds = time.perf_counter() - start
    result = {"peak_rss": _peak_rss(), "first_above": _peak_rss() - before, "seconds": seconds}
    result["finite"] = bool(np.isfinite(height).all())
    del height
    # What the first call leaves resident once its result is gone: the runtime keeps the pages
    # of the buffers it freed, and a later call reuses them, so its own peak counts only pages
    # beyond those; both peaks are also reported above the state before the first call.
    result["retained"] = _resident() - before
    if not _reset_peak():
        return {**result, "status": "ok"}
    warm_before = _resident()
    jax.block_until_ready(hr.reconstruct(maps, SEED).height)
    warm = _peak_rss() - warm_before
    return {**result, "warm_above": warm, "warm_total": warm_before - before + warm, "status": "ok"}


def _reset_peak() -> bool:
    """Reset the kernel's high-water mark of this process (``/proc/self/clear_refs``); False
    where it cannot be."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
    except OSError:
        return False
    return True


def devices(plan: Plan, echo) -> list[dict]:
    """Maps per second for a stack of 8 maps on 1 and on 4 devices (`shard_batch`), in a fresh
    process with 4 host devices (``--xla_force_host_platform_device_count=4``): on a CPU they
    share its cores, so this measures the split's overhead more than a gain."""
    size = plan.ratio_sizes[0]
    flags = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=4".strip()
    result = _child(["devices", str(size)], timeout=900, env={**os.environ, "XLA_FLAGS": flags})
    result["size"] = size
    if "per_second" in result:
        for count, rate in result["per_second"].items():
            echo(f"  batch of 8 at {size}² on {count} device(s): {rate:.1f} maps/s")
    return [result]


def _devices_child(size: int) -> dict:
    stack = np.stack([np.asarray(make_codes(size, SEED))] * 8)
    rates = {}
    for count in (1, len(jax.devices())):
        placed = hr.shard_batch(stack, jax.devices()[:count])
        seconds = best_time(lambda m: hr.reconstruct(m, SEED).height, placed, 3)
        rates[str(count)] = 8 / seconds
    return {"per_second": rates, "status": "ok"}


def _resident() -> int:
    """This process's resident memory now, in bytes (``VmRSS``)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    return 0


def _peak_rss() -> int:
    """This process's peak resident memory in bytes.

    Linux keeps ``ru_maxrss`` across ``exec``, so a child started by a large parent would report
    the parent's peak; ``VmHWM`` belongs to the child's own address space.
    """
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # KiB on Linux


def cpu_ticks() -> tuple[int, int] | None:
    """``(steal, total)`` CPU ticks of the machine since boot, from ``/proc/stat``; `None` where
    the file does not exist. Steal is the time the hypervisor gave this virtual machine's CPUs to
    others: timings taken while it is high are slow for reasons outside the code."""
    try:
        fields = [int(f) for f in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:9]]
    except (OSError, ValueError):
        return None
    return (fields[7] if len(fields) > 7 else 0), sum(fields)


def steal_share(before, after) -> float | None:
    """The share of CPU time stolen between two `cpu_ticks` readings."""
    if before is None or after is None or after[1] <= before[1]:
        return None
    return (after[0] - before[0]) / (after[1] - before[1])


def run(plan: Plan, echo=print, save=None) -> dict:
    """Every part of the suite; `save` (if given) is called with the result after each part, so
    that a part that fails keeps the ones before it."""
    save = save or (lambda result: None)
    echo("speed: ratios")
    ticks = cpu_ticks()
    result = {"ratios": ratios(plan, echo), "passes": PASSES, "targets": TARGETS}
    result["steal"] = {"ratios": steal_share(ticks, cpu_ticks())}
    if result["steal"]["ratios"] is not None:
        echo(f"  CPU time stolen by the hypervisor during the ratios: {result['steal']['ratios']:.0%}")
    save(result)
    echo("speed: time against size")
    ticks = cpu_ticks()
    result["sizes"] = growth(plan, echo)
    result["steal"]["sizes"] = steal_share(ticks, cpu_ticks())
    exponents = {}
    for method in HOME:
        points = [(r["size"], r["seconds"]) for r in result["sizes"] if r["method"] == method and "seconds" in r]
        if points:
            exponents[method] = fitted_exponent(points)
    result["exponents"] = exponents
    save(result)
    for part, title, measure in (
        ("command_line", "the command line against its floor", command_line),
        ("compile", "first-call compile time", compile_times),
        ("devices", "a batch over devices", devices),
        ("memory", "peak memory", memory),
    ):
        echo(f"speed: {title}")
        result[part] = measure(plan, echo) if part != "memory" or available("fft", SEED) else []
        save(result)
    return result


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "compile":
        print(json.dumps(_compile_child(argv[1], int(argv[2]))))
        return
    if argv and argv[0] == "devices":
        print(json.dumps(_devices_child(int(argv[1]))))
        return
    if argv and argv[0] == "memory":
        print(json.dumps(_memory_child(int(argv[1]), argv[2])))
        return
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("mode", choices=sorted(PLANS))
    parser.add_argument("out", type=Path)
    parser.add_argument(
        "--part", choices=("ratios", "memory"), help="measure only this part again, into the existing speed.json"
    )
    args = parser.parse_args(argv)
    echo = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731
    if args.part is not None:
        result = json.loads((args.out / "speed.json").read_text())
        if args.part == "memory":
            result["memory"] = memory(PLANS[args.mode], echo)
        else:
            ticks = cpu_ticks()
            result.update(ratios=ratios(PLANS[args.mode], echo), passes=PASSES)
            result.setdefault("steal", {})["ratios"] = steal_share(ticks, cpu_ticks())
        result["targets"] = TARGETS
        (args.out / "speed.json").write_text(json.dumps(result, indent=1))
        return
    args.out.mkdir(parents=True, exist_ok=True)
    run(
        PLANS[args.mode],
        echo=echo,
        save=lambda result: (args.out / "speed.json").write_text(json.dumps(result, indent=1)),
    )


if __name__ == "__main__":
    main()
