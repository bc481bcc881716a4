"""Transition-aware dequantization: each channel read between the code edges its neighbours cross.

    python benchmarks/dequantize_study.py            # 256², every smooth surface: results/dequantize_study/
    python benchmarks/dequantize_study.py --quick    # 96², two surfaces, printed

Least squares reads each code as its cell's centre. On a smooth surface a channel's codes form
bands, and where the code changes between two neighbours the true channel crossed that code's edge
between them: the transitions place the value to much better than one code. This study reads
every channel of the map that way, then solves with the library:

- **in a band** (a run of one code that borders both lower and higher codes), the value is the
  linear interpolation between the two edges by the pixel's distances to the nearest lower and the
  nearest higher pixel (Euclidean distance transforms, periodic under wrap-around),
  ``low + w · a / (a + b)``, ``a = d_low − ½``, ``b = d_high − ½``;
- **on a plateau** (a run that borders codes on one side only: a local extremum of the channel),
  a quadratic cap: with ``s = d − ½`` the depth into the plateau, ``A`` its largest depth and
  ``t`` the mean width of the band around it, the cap ``edge ± w (2As − s²) / (2At + t²)`` is the
  parabola that meets the plateau's edge and the band's far edge at their distances, clipped to the
  cell;
- elsewhere (a map of one code) the cell's centre.

Every value stays inside its code's cell, so the dequantized map re-encodes to the given codes.
Each row: RMSE modulo the null space over least squares' on the codes (``method="auto"``), for
least squares on the dequantized normals, and for `Consistent` given those normals as its slopes to
be nearest (least squares on dequantized slopes, projected onto the consistent set), with the share
of pixels that re-encode. Wrap-around, float64, 8-bit truncation, the seed's scale σ = 4. It is a
design study for the smooth-surface target of quantization-consistent reconstruction, not a method
of the library.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from scipy import ndimage

jax.config.update("jax_enable_x64", True)

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from cases import study_maps  # noqa: E402
from tables import markdown  # noqa: E402

import heightrecon as hr  # noqa: E402
from heightrecon._cells import code_intervals  # noqa: E402
from heightrecon._encoding import quantization_step  # noqa: E402
from heightrecon._problem import Problem  # noqa: E402

RESULTS = HERE / "results" / "dequantize_study"
BITS = 8
#: The part of a code step kept inside each end of a cell, so that every value re-encodes to its code.
INSIDE = 1e-6
BAND_RULES = ("linear", "cubic", "capped")

_NEIGHBOURS = ((1, 0), (-1, 0), (0, 1), (0, -1))


def dequantize_channel(codes: np.ndarray) -> dict[str, np.ndarray]:
    """One channel's codes ``(H, W)`` read between the edges its transitions cross, by each of the
    band readings `BAND_RULES`."""
    shape = codes.shape
    # Wrap-around: the map tiled 3 × 3, read in its middle tile, so that distances, runs and
    # neighbours continue across the map's edges.
    tiled = np.tile(codes, (3, 3))
    inner = (slice(shape[0], 2 * shape[0]), slice(shape[1], 2 * shape[1]))
    d_low = np.full(tiled.shape, np.inf)
    d_high = np.full(tiled.shape, np.inf)
    labels = np.zeros(tiled.shape, np.int64)
    count = 0
    nearest_low = np.zeros((2, *tiled.shape), np.int64)
    nearest_high = np.zeros((2, *tiled.shape), np.int64)
    for k in np.unique(codes):
        at = tiled == k
        below, above = tiled < k, tiled > k
        for side, distance, nearest in ((below, d_low, nearest_low), (above, d_high, nearest_high)):
            if side.any():
                d, where = ndimage.distance_transform_edt(~side, return_indices=True)
                distance[at] = d[at]
                nearest[:, at] = where[:, at]
        runs, n = ndimage.label(at)
        labels[at] = runs[at] + count
        count += n

    lower_nb = np.zeros(tiled.shape, bool)
    higher_nb = np.zeros(tiled.shape, bool)
    for dy, dx in _NEIGHBOURS:
        other = np.roll(tiled, (dy, dx), axis=(0, 1))
        lower_nb |= other < tiled
        higher_nb |= other > tiled
    index = np.arange(1, count + 1)
    run_lower = np.zeros(count + 1, bool)
    run_higher = np.zeros(count + 1, bool)
    run_lower[1:] = ndimage.maximum(lower_nb, labels, index).astype(bool)
    run_higher[1:] = ndimage.maximum(higher_nb, labels, index).astype(bool)

    low, high = (np.asarray(end) for end in code_intervals(jnp.asarray(tiled), BITS, "truncate", jnp.float64))
    width = high - low
    band = run_lower[labels] & run_higher[labels]
    a, b = d_low - 0.5, d_high - 0.5
    band_width = np.where(np.isfinite(d_low) & np.isfinite(d_high), d_low + d_high - 1, np.nan)
    span = np.where(band, a + b, 1)
    u = a / span
    # The widths of the bands beyond the run's two edges (at the nearest lower and higher pixel)
    # give the channel's slope there.
    below_width = band_width[nearest_low[0], nearest_low[1]]
    above_width = band_width[nearest_high[0], nearest_high[1]]
    below_width = np.where(np.isfinite(below_width), below_width, span)
    above_width = np.where(np.isfinite(above_width), above_width, span)
    # Monotone piecewise-cubic: at each edge the harmonic mean of the two bands' secant slopes (in
    # units of the run's own), so that a wide run between two narrow bands is level in its middle.
    start_slope = 2 * span / (below_width + span)
    end_slope = 2 * span / (above_width + span)
    with np.errstate(invalid="ignore"):  # NaN off the bands (no edge on one side), dropped below
        cubic = u**2 * (3 - 2 * u) + start_slope * u * (1 - u) ** 2 - end_slope * u**2 * (1 - u)
    # Capped: from the nearer edge the channel climbs at the slope of the band beyond it, up to the
    # cell's centre (a terrace is level at its centre between its edges).
    capped = np.where(a <= b, np.minimum(0.5, a / below_width), 1 - np.minimum(0.5, b / above_width))
    fractions = {"linear": u, "cubic": cubic, "capped": capped}
    values = {rule: np.where(band, low + width * fraction, (low + high) / 2) for rule, fraction in fractions.items()}

    for top_side in (True, False):  # plateaus at a maximum, then at a minimum
        plateau = run_lower[labels] & ~run_higher[labels] if top_side else run_higher[labels] & ~run_lower[labels]
        if not plateau.any():
            continue
        depth = np.where(plateau, (d_low if top_side else d_high) - 0.5, 0)
        deepest = np.zeros(count + 1)
        deepest[1:] = ndimage.maximum(depth, labels, index)
        # The width of the band around each plateau: the mean over the pixels that border it.
        total = np.zeros(count + 1)
        seen = np.zeros(count + 1)
        for dy, dx in _NEIGHBOURS:
            neighbour_label = np.roll(labels, (dy, dx), axis=(0, 1))
            neighbour_plateau = np.roll(plateau, (dy, dx), axis=(0, 1))
            neighbour_code = np.roll(tiled, (dy, dx), axis=(0, 1))
            beside = neighbour_plateau & ((neighbour_code > tiled) if top_side else (neighbour_code < tiled))
            beside &= np.isfinite(band_width)
            np.add.at(total, neighbour_label[beside], band_width[beside])
            np.add.at(seen, neighbour_label[beside], 1)
        around = np.where(seen > 0, total / np.maximum(seen, 1), deepest)
        big_a, t = deepest[labels], np.maximum(around[labels], 0.5)
        rise = width * (2 * big_a * depth - depth**2) / (2 * big_a * t + t**2)
        cap = low + rise if top_side else high - rise
        values = {rule: np.where(plateau, cap, value) for rule, value in values.items()}

    return {rule: np.clip(value, low + INSIDE * width, high - INSIDE * width)[inner] for rule, value in values.items()}


def dequantize(codes: np.ndarray) -> dict[str, np.ndarray]:
    """Every channel of an 8-bit truncated map ``(H, W, 3)`` dequantized by each band reading:
    float normals, not unit."""
    channels = [dequantize_channel(codes[..., c]) for c in range(3)]
    return {rule: np.stack([channel[rule] for channel in channels], axis=-1) for rule in BAND_RULES}


def consistent_nearest(unit: np.ndarray, codes: np.ndarray, disc: hr.Discretization) -> jax.Array:
    """`Consistent` with the slopes of `unit` as those to be nearest, in the cells of `codes`."""
    p, q = hr.slopes_from_normals(jnp.asarray(unit), disc)
    outline = Problem.outline(
        codes.shape[:-1], jnp.float64, disc, quantization_step=quantization_step(BITS), storage=(BITS, "truncate")
    )
    problem = dataclasses.replace(outline, p=p, q=q, codes=jnp.asarray(codes))
    return hr.Consistent().solve(problem).height


def study(size: int, names, schemes, echo=print) -> list[dict]:
    rows = []
    for case in study_maps(size, names, schemes):
        row, _ = case.baseline()
        base = row["ls_rmse"]
        truth_normals = np.asarray(hr.normals_from_height(jnp.asarray(case.truth), case.disc))
        centres = np.asarray(hr.decode(case.codes))
        row["channel_rmse_centres"] = _channel_rmse(centres, truth_normals)
        row["channel_low_centres"] = _low_frequency_rms(centres, truth_normals)
        start = time.perf_counter()
        readings = dequantize(case.codes)
        row["dequantize_seconds"] = time.perf_counter() - start
        for band_rule, read in readings.items():
            assert np.array_equal(np.asarray(hr.encode(jnp.asarray(read), bits=BITS)), case.codes)
            unit = read / np.linalg.norm(read, axis=-1, keepdims=True)
            on_read = np.asarray(hr.reconstruct(unit, case.disc, bits=BITS).height)
            projected = np.asarray(consistent_nearest(unit, case.codes, case.disc))
            row[f"{band_rule}_channel_rmse"] = _channel_rmse(read, truth_normals)
            row[f"{band_rule}_channel_low"] = _low_frequency_rms(read, truth_normals)
            row[f"{band_rule}_ls"] = case.error(on_read) / base
            row[f"{band_rule}_ls_reencoded"] = case.share(on_read)
            row[f"{band_rule}_consistent"] = case.error(projected) / base
            row[f"{band_rule}_consistent_reencoded"] = case.share(projected)
        echo(
            f"{case.surface} {row['rule']}: consistent {_ratio(row, 'consistent')}; "
            + "; ".join(
                f"{rule}: channels {row[f'{rule}_channel_rmse'] / row['channel_rmse_centres']:.3f}, "
                f"LS {_ratio(row, f'{rule}_ls')}, consistent {_ratio(row, f'{rule}_consistent')}"
                for rule in BAND_RULES
            )
        )
        rows.append(row)
    return rows


def _channel_rmse(normals: np.ndarray, truth: np.ndarray) -> float:
    """The RMS error of the x and y channels."""
    return float(np.sqrt(np.mean((normals - truth)[..., :2] ** 2)))


#: The frequencies, in cycles per map, that `_low_frequency_rms` keeps.
LOW_CYCLES = 2


def _low_frequency_rms(normals: np.ndarray, truth: np.ndarray) -> float:
    """The RMS of the x and y channels' error at frequencies of at most `LOW_CYCLES` cycles per
    map on each axis (mean included): the part that integrates into the heights' error."""
    spectrum = np.fft.fft2(np.moveaxis((normals - truth)[..., :2], -1, 0), axes=(-2, -1))
    ky = np.abs(np.fft.fftfreq(normals.shape[0]) * normals.shape[0])[:, None]
    kx = np.abs(np.fft.fftfreq(normals.shape[1]) * normals.shape[1])[None, :]
    kept = (ky <= LOW_CYCLES) & (kx <= LOW_CYCLES)
    power = np.sum(np.abs(spectrum[:, kept]) ** 2) / (normals.shape[0] * normals.shape[1]) ** 2
    return float(np.sqrt(power / 2))


def _ratio(row: dict, key: str) -> str:
    return f"{row[key]:.3f} ({row[key + '_reencoded']:.4f})"


def table(rows: list[dict]) -> str:
    headers = ["surface", "rule", "LS RMSE", "consistent / LS (re-encodes)"]
    for rule in BAND_RULES:
        headers += [
            f"{rule}: channel RMSE / centres'",
            f"{rule}: its ≤ {LOW_CYCLES} cycles / centres'",
            f"{rule}: LS / LS",
            f"{rule}: consistent / LS (re-encodes)",
        ]
    body = []
    for r in rows:
        line = [r["surface"], r["rule"], f"{r['ls_rmse']:.3g}", _ratio(r, "consistent")]
        for rule in BAND_RULES:
            line += [
                f"{r[f'{rule}_channel_rmse'] / r['channel_rmse_centres']:.3f}",
                f"{r[f'{rule}_channel_low'] / r['channel_low_centres']:.2f}",
                f"{r[f'{rule}_ls']:.3f}",
                _ratio(r, f"{rule}_consistent"),
            ]
        body.append(line)
    return markdown(headers, body)


def main(argv=None) -> None:
    parsed = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parsed.add_argument("--quick", action="store_true", help="96², sinusoid and bumps, printed")
    args = parsed.parse_args(argv)
    if args.quick:
        print(table(study(96, ("sinusoid", "gaussian-bumps"), ("centred",))))
        return
    rows = study(256, ("sinusoid", "gaussian-bumps", "peaks", "vase"), ("centred", "one-sided"))
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "dequantize_study.json").write_text(json.dumps(rows, indent=1) + "\n")
    caption = (
        "Transition-aware dequantization (256², wrap-around, 8-bit truncation, σ = 4, float64): RMSE modulo "
        "the null space over least squares' on the codes, and the share of pixels that re-encode."
    )
    (RESULTS / "dequantize_study.md").write_text(caption + "\n\n" + table(rows) + "\n")
    print(table(rows))


if __name__ == "__main__":
    main()
