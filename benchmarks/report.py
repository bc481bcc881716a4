"""Markdown tables and figures from the suites' CSV files: nothing here is typed by hand."""

from __future__ import annotations

import csv
import functools
import math
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from tables import markdown

from heightrecon import quantization_step

DPI = 90
SEED_DISC = "centred/wrap"


def read_csv(path: Path) -> list[dict]:
    with open(path, newline="") as file:
        return list(csv.DictReader(file))


def _number(text: str) -> float:
    return float(text) if text not in ("", None) else math.nan


def _sci(value: float) -> str:
    return "—" if math.isnan(value) else f"{value:.2e}"


def _cell(row: dict | None, key: str = "rmse", fmt=_sci) -> str:
    if row is None:
        return ""
    if row["status"] != "ok":
        return row["status"]
    return fmt(_number(row[key]))


def _methods(rows: list[dict]) -> list[str]:
    seen = []
    for row in rows:
        if row["method"] not in seen:
            seen.append(row["method"])
    return seen


def _markdown(header: list[str], body: list[list[str]]) -> str:
    return markdown(header, body) + "\n"


def _encoding(row: dict) -> str:
    return "float" if row["bits"] == "0" else f"{row['bits']}-bit {row['rounding']}"


def _pivot(rows, key_of, value="rmse", fmt=_sci):
    """Rows keyed by `key_of(row)`, one column per method."""
    methods = _methods(rows)
    table = defaultdict(dict)
    order = []
    for row in rows:
        k = key_of(row)
        if k not in table:
            order.append(k)
        table[k][row["method"]] = row
    body = [list(k) + [_cell(table[k].get(m), value, fmt) for m in methods] for k in order]
    return methods, body


def seed_table(rows: list[dict]) -> str:
    seed = [r for r in rows if r["study"] == "seed"]
    if not seed:
        return ""
    header = [
        "method",
        "RMSE",
        "RMSE (grey levels)",
        "max error",
        "re-encoded exact",
        "angular error (°)",
        "slope residual",
        "time (s)",
    ]
    body = []
    for r in seed:
        if r["status"] != "ok":
            body.append([r["method"], r["status"]] + [""] * (len(header) - 2))
            continue
        rmse = _number(r["rmse"])
        body.append(
            [
                r["method"],
                _sci(rmse),
                f"{rmse * 255:.3g}",
                _sci(_number(r["max_error"])),
                f"{100 * _number(r['exact_fraction']):.1f} %",
                f"{_number(r['angular_error_deg']):.3g}",
                _sci(_number(r["slope_residual"])),
                f"{_number(r['seconds']):.3g}",
            ]
        )
    residual = _number(seed[0]["consistency_residual"])
    note = (
        f"The author's `BricksNormal.png` ({seed[0]['height']}×{seed[0]['width']}, 8-bit, "
        f"truncating encoder), read from the file; centred differences, wrap-around, scale 4, "
        f"left-handed, y up (Section 2.5). Largest consistency residual of the map "
        f"(Eq 18–24): {_sci(residual)}.\n\n"
    )
    return note + _markdown(header, body)


def surfaces_table(rows: list[dict], bits: str) -> str:
    chosen = [r for r in rows if r["study"] == "surfaces" and r["bits"] == bits]
    if not chosen:
        return ""

    def key_of(r):
        return r["surface"], f"{r['height']}×{r['width']}"

    methods, body = _pivot(chosen, key_of)
    what = "float (unquantized)" if bits == "0" else "8-bit, truncating encoder"
    note = (
        f"RMSE modulo the null space, height range 1; the seed's discretization "
        f"(centred, wrap-around, scale 4); {what}; no added noise."
    )
    header = ["surface", "size", *methods]
    if bits != "0" and {"telescoping", "fft"} <= set(methods):
        # The least-squares target: at least 5× telescoping's accuracy on analytic surfaces, better
        # on the textures.
        header += ["telescoping ÷ least squares", "target", "met"]
        by_key = defaultdict(dict)
        for r in chosen:
            by_key[key_of(r)][r["method"]] = r
        for cells in body:
            rows = by_key[tuple(cells[:2])]
            ratio = _number(rows["telescoping"]["rmse"]) / _number(rows["fft"]["rmse"])
            target = 5.0 if rows["fft"]["kind"] == "analytic" else 1.0
            met = ratio >= target if target > 1 else ratio > target
            cells += [f"{ratio:.1f} ×", f"≥ {target:g} ×" if target > 1 else "> 1 ×", "yes" if met else "no"]
        note += " Least squares: the FFT solve."
    return note + "\n\n" + _markdown(header, body)


def discretization_table(rows: list[dict]) -> str:
    chosen = [
        r
        for r in rows
        if r["study"] == "grid" and r["bits"] == "8" and r["rounding"] == "truncate" and _number(r["noise"]) == 0
    ]
    if not chosen:
        return ""
    methods, body = _pivot(chosen, lambda r: (r["surface"], r["disc"]))
    size = f"{chosen[0]['height']}×{chosen[0]['width']}"
    note = (
        f"RMSE by scheme and boundary rule (scale 4), 8-bit truncating encoder, no added noise, "
        f"{size} (elevation model: its top-left crop). `n/a`: the method does not solve that rule.\n\n"
    )
    return note + _markdown(["surface", "discretization", *methods], body)


STORAGE_DISCS = (SEED_DISC, "one-sided/free")


def storage_table(rows: list[dict], value: str) -> str:
    chosen = [r for r in rows if r["study"] == "grid" and r["disc"] in STORAGE_DISCS and _number(r["noise"]) == 0]
    if not chosen:
        return ""
    fmt = _sci if value == "rmse" else (lambda v: "—" if math.isnan(v) else f"{100 * v:.1f} %")
    chosen.sort(key=lambda r: (r["surface"], STORAGE_DISCS.index(r["disc"])))
    methods, body = _pivot(chosen, lambda r: (r["surface"], r["disc"], _encoding(r)), value, fmt)
    what = "RMSE" if value == "rmse" else "Fraction of pixels whose re-encoded normal equals the input byte for byte"
    note = f"{what} by bit depth and encoder rounding, for the seed's rule and a non-periodic one; no added noise.\n\n"
    return note + _markdown(["surface", "discretization", "storage", *methods], body)


def noise_table(rows: list[dict]) -> str:
    chosen = [
        r
        for r in rows
        if r["study"] == "grid" and r["disc"] == SEED_DISC and r["bits"] == "8" and r["rounding"] == "truncate"
    ]
    if not chosen:
        return ""
    methods, body = _pivot(chosen, lambda r: (r["surface"], r["noise"]))
    note = (
        "RMSE against Gaussian noise added to each normal component before 8-bit truncating "
        f"storage (std in normal units; one 8-bit code is {quantization_step(8):.4f}); seed "
        "discretization.\n\n"
    )
    return note + _markdown(["surface", "noise std", *methods], body)


ACCURACY_TABLES = {
    "seed": seed_table,
    "surfaces-8bit": lambda rows: surfaces_table(rows, "8"),
    "surfaces-float": lambda rows: surfaces_table(rows, "0"),
    "discretizations": discretization_table,
    "storage-rmse": lambda rows: storage_table(rows, "rmse"),
    "storage-exact": lambda rows: storage_table(rows, "exact_fraction"),
    "noise": noise_table,
}


def _series(rows, x_of, methods):
    out = {}
    for m in methods:
        points = sorted((x_of(r), _number(r["rmse"])) for r in rows if r["method"] == m and r["status"] == "ok")
        if points:
            out[m] = points
    return out


def _by_surface_figure(rows, x_of, xlabel, path: Path, xscale="linear", xticks=None):
    surfaces = list(dict.fromkeys(r["surface"] for r in rows))
    if not surfaces:
        return
    methods = _methods(rows)
    styles = [("o", "-"), ("s", "--"), ("^", "-."), ("v", ":"), ("D", "-"), ("x", "--"), ("*", "-.")]
    fig, axes = plt.subplots(1, len(surfaces), figsize=(4 * len(surfaces), 3.4), squeeze=False)
    for ax, surface in zip(axes[0], surfaces, strict=True):
        for k, (m, points) in enumerate(_series([r for r in rows if r["surface"] == surface], x_of, methods).items()):
            xs, ys = zip(*points, strict=True)
            marker, line = styles[k % len(styles)]
            ax.plot(xs, np.maximum(ys, 1e-17), marker=marker, linestyle=line, label=m, alpha=0.85)
        ax.set_yscale("log")
        if xscale == "symlog":
            positive = sorted({x_of(r) for r in rows if x_of(r) > 0})
            ax.set_xscale("symlog", linthresh=positive[0] if positive else 1.0)
            ax.set_xticks([0.0, *positive], ["0"] + [f"{x:g}" for x in positive])
        else:
            ax.set_xscale(xscale)
        if xticks:
            ax.set_xticks(*xticks)
        ax.set_title(surface)
        ax.set_xlabel(xlabel)
        ax.grid(True, alpha=0.3)
    axes[0][0].set_ylabel("RMSE modulo null space")
    axes[0][-1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def accuracy_figures(rows: list[dict], folder: Path) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    grid = [r for r in rows if r["study"] == "grid" and r["disc"] == SEED_DISC]
    bits_rows = [r for r in grid if _number(r["noise"]) == 0 and r["rounding"] in ("truncate", "none")]
    position = {"8": 8, "16": 16, "0": 24}
    _by_surface_figure(
        bits_rows,
        lambda r: position[r["bits"]],
        "bits per channel",
        folder / "error_vs_bits.png",
        xticks=([8, 16, 24], ["8", "16", "float"]),
    )
    noise_rows = [r for r in grid if r["bits"] == "8" and r["rounding"] == "truncate"]
    _by_surface_figure(
        noise_rows,
        lambda r: _number(r["noise"]),
        "noise std (normal units)",
        folder / "error_vs_noise.png",
        xscale="symlog",
    )
    return [folder / "error_vs_bits.png", folder / "error_vs_noise.png"]


def error_map_figure(maps: dict[str, np.ndarray], path: Path, title: str) -> None:
    """One panel per method, a shared symmetric colour scale (height units)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    names = list(maps)
    fig, axes = plt.subplots(1, len(names), figsize=(2.6 * len(names), 2.9), squeeze=False)
    for ax, name in zip(axes[0], names, strict=True):
        error = maps[name]
        limit = max(float(np.abs(error).max()), 1e-300)
        image = ax.imshow(error, cmap="RdBu", vmin=-limit, vmax=limit, interpolation="nearest")
        ax.set_title(f"{name}\n±{limit:.1e}", fontsize=8)
        ax.set_xticks([])
        ax.set_yticks([])
        fig.colorbar(image, ax=ax, fraction=0.046, pad=0.02)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def write_tables(tables: dict[str, str], folder: Path) -> Path:
    """Each table in ``tables/<name>.md`` and all of them in ``tables.md``."""
    (folder / "tables").mkdir(parents=True, exist_ok=True)
    parts = []
    for name, text in tables.items():
        if not text:
            continue
        (folder / "tables" / f"{name}.md").write_text(text)
        parts.append(f"### {name}\n\n{text}")
    (folder / "tables.md").write_text("\n".join(parts))
    return folder / "tables.md"


def accuracy_tables(rows: list[dict]) -> dict[str, str]:
    return {name: make(rows) for name, make in ACCURACY_TABLES.items()}


def _seconds(value) -> str:
    return "—" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.3g}"


def _steal_note(share, during: str) -> str:
    if share is None:
        return ""
    return f" The hypervisor took {share:.0%} of the CPU time during {during} (steal)."


def speed_tables(speed: dict) -> dict[str, str]:
    targets = speed.get("targets", {})
    body = []
    pairs = {r["size"]: r["seconds"] for r in speed["ratios"] if r["quantity"] == "rfft2+irfft2"}
    for r in speed["ratios"]:
        if r["quantity"] == "rfft2+irfft2":
            continue
        if r.get("status") == "n/a":
            body.append([r["quantity"], f"{r['size']}²", "n/a", "", "", "", ""])
            continue
        target = targets.get(r["quantity"])
        base = "forward solve" if r["quantity"] == "grad-fft" else "FFT pair"
        on_jitted = r.get("target_on") == "over_jitted"
        ok = "" if target is None else ("yes" if r["over_jitted" if on_jitted else "ratio"] <= target else "no")
        faults = f"{r['faults']:.0f} / {r['base_faults']:.0f}" if "faults" in r else ""
        ratio = f"{r['ratio']:.2f} × {base}"
        if "over_jitted" in r:
            ratio += f" ({r['over_jitted']:.2f} × jitted)"
        body.append(
            [
                r["quantity"],
                f"{r['size']}²",
                _seconds(r["seconds"]),
                ratio,
                (f"≤ {target:g} × jitted" if on_jitted else f"≤ {target:g}") if target else "",
                ok,
                faults,
            ]
        )
    passes = speed.get("passes", 1)
    spread = "" if passes == 1 else f", in {passes} passes through the table"
    ratio_note = (
        "float32, best of several calls of a jitted solve, in one process, each ratio's two "
        f"functions called alternately{spread}. The FFT pair alone: "
        + ", ".join(f"{size}² {_seconds(s)} s" for size, s in sorted(pairs.items()))
        + ". Page faults: the median minor page faults of one call, against those of the "
        "ratio's baseline (fresh pages mapped for temporaries)."
        + _steal_note(speed.get("steal", {}).get("ratios"), "these calls")
        + "\n\n"
    )
    tables = {
        "speed-ratios": ratio_note
        + _markdown(["quantity", "size", "time (s)", "ratio", "target", "met", "page faults / baseline"], body)
    }

    command_rows = speed.get("command_line", [])
    if command_rows:
        target = targets.get("command-line", math.inf)
        tables["speed-command-line"] = (
            "`heightrecon height` on an 8-bit PNG of the seed's rule (bricks), as a fresh process, "
            "against a script that imports JAX, reads the PNG with OpenImageIO, runs one FFT pair and "
            "writes a 16-bit PNG of a smooth field, as a height is (runs alternating). The first run "
            "of the command starts with an empty compilation cache; the later ones (best of two) load "
            "what it compiled. The last column is the floor as first written, which writes the 8-bit "
            "channel back: its 256 levels compress, and write, much faster than a height's.\n\n"
            + _markdown(
                [
                    "size",
                    "first run (s)",
                    "later runs (s)",
                    "floor (s)",
                    "ratio",
                    "target",
                    "met",
                    "channel-copy floor (s)",
                ],
                [
                    [
                        f"{r['size']}²",
                        f"{r.get('cold_seconds', math.nan):.2f}",
                        f"{r['seconds']:.2f}",
                        f"{r['floor_seconds']:.2f}",
                        f"{r['ratio']:.2f} (first {r.get('cold_ratio', math.nan):.2f})",
                        f"≤ {target:g}",
                        "yes" if r["ratio"] <= target else "no",
                        f"{r.get('copy_floor_seconds', math.nan):.2f}",
                    ]
                    for r in command_rows
                ],
            )
        )

    device_rows = [r for r in speed.get("devices", []) if "per_second" in r]
    if device_rows:
        tables["speed-devices"] = (
            "A stack of 8 maps (8-bit codes, the seed's rule, FFT) reconstructed in one eager call, "
            "split over devices by `shard_batch`, in a process with 4 host devices "
            "(`--xla_force_host_platform_device_count=4`). On a CPU the host devices share its cores.\n\n"
            + _markdown(
                ["size", "devices", "maps per second"],
                [[f"{r['size']}²", n, f"{rate:.1f}"] for r in device_rows for n, rate in r["per_second"].items()],
            )
        )

    sizes = sorted({r["size"] for r in speed["sizes"] if "seconds" in r})
    methods = list(dict.fromkeys(r["method"] for r in speed["sizes"]))
    body = []
    for m in methods:
        times = {r["size"]: r["seconds"] for r in speed["sizes"] if r["method"] == m and "seconds" in r}
        if not times:
            body.append([m] + ["n/a"] * len(sizes) + [""])
            continue
        alpha = speed["exponents"].get(m, math.nan)
        body.append([m] + [_seconds(times.get(s)) for s in sizes] + ["—" if math.isnan(alpha) else f"{alpha:.2f}"])
    tables["speed-sizes"] = (
        "Seconds per solve (float32, jitted) against the side of a square map, and the "
        "exponent α of t ∝ n^α (n pixels) fitted on the three largest sizes; "
        "— where a method stopped growing."
        + _steal_note(speed.get("steal", {}).get("sizes"), "the study")
        + "\n\n"
        + _markdown(["method"] + [f"{s}²" for s in sizes] + ["α"], body)
    )

    body = []
    for r in speed["compile"]:
        if "compile" not in r:
            body.append([r["method"], f"{r['size']}²", r.get("status", "?"), "", "", ""])
            continue
        target = targets.get("compile", math.inf)
        body.append(
            [
                r["method"],
                f"{r['size']}²",
                _seconds(r["first_call"]),
                _seconds(r["later_call"]),
                _seconds(r["compile"]),
                "yes" if r["compile"] <= target else "no",
            ]
        )
    tables["speed-compile"] = (
        f"First call minus a later call, each method in a fresh process; target "
        f"≤ {targets.get('compile', math.nan):g} s.\n\n"
        + _markdown(["method", "size", "first call (s)", "later call (s)", "compile (s)", "met"], body)
    )
    body = []
    for r in speed.get("memory", []):
        if "first_above" not in r:
            body.append([f"{r['size']}²", r.get("input", "?"), r.get("status", "?"), r.get("note", ""), "", "", ""])
            continue
        out = r["size"] ** 2 * 4
        target = targets.get(f"memory-{r.get('input', 'codes')}", math.inf)
        warm, total, retained = r.get("warm_above"), r.get("warm_total"), r.get("retained")
        met = functools.partial(_memory_met, out=out, target=target, finite=r["finite"])
        body.append(
            [
                f"{r['size']}²",
                r.get("input", "normals"),
                f"{r['first_above'] / out:.2f} ({r['peak_rss'] / 2**30:.2f} GiB peak)",
                "?" if retained is None else f"{retained / out:.2f}",
                "?" if warm is None else f"{warm / out:.2f}",
                "?" if total is None else f"{total / out:.2f}",
                _seconds(r["seconds"]),
                f"≤ {target:g}",
                f"{met(r['first_above'])} / {met(total)}",
            ]
        )
    if body:
        tables["speed-memory"] = (
            "Peak resident memory of `reconstruct(map, seed rule)` as users call it (eager, NumPy "
            "8-bit codes or float32 normals, FFT), each in a fresh process, above its resident memory "
            "just before the call, in output images (H·W float32), the peak counter reset before each "
            "call. The first call includes compiling. The runtime keeps the pages of the buffers it "
            "frees, and a later call reuses those the first left resident: its own peak counts only "
            "the pages beyond them, so it is also given in all, above the state before the first call, "
            "and the targets are read on that. NumPy-allocated maps are copied once into aligned memory "
            "(0.75 outputs for codes, 3 for normals), which the solve's first pass frees (from 2048² "
            "pixels the transform solves run in two passes).\n\n"
            + _markdown(
                [
                    "size",
                    "input",
                    "first call (outputs)",
                    "left resident",
                    "later call, beyond that",
                    "later call, in all",
                    "first call (s)",
                    "target",
                    "met (first / later)",
                ],
                body,
            )
        )
    return tables


def _memory_met(above, *, out: int, target: float, finite: bool) -> str:
    return "?" if above is None else ("yes" if above / out <= target and finite else "no")


def speed_figure(speed: dict, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(5.5, 4))
    methods = list(dict.fromkeys(r["method"] for r in speed["sizes"]))
    for m in methods:
        points = sorted((r["size"], r["seconds"]) for r in speed["sizes"] if r["method"] == m and "seconds" in r)
        if points:
            xs, ys = zip(*points, strict=True)
            alpha = speed["exponents"].get(m, math.nan)
            ax.loglog(np.square(xs), ys, marker="o", label=f"{m} (α = {alpha:.2f})")
    pair = sorted((r["size"], r["seconds"]) for r in speed["ratios"] if r["quantity"] == "rfft2+irfft2")
    if pair:
        xs, ys = zip(*pair, strict=True)
        ax.loglog(np.square(xs), ys, "k--", label="rfft2 + irfft2")
    ax.set_xlabel("pixels")
    ax.set_ylabel("seconds per solve")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def precision_table(rows: list[dict]) -> str:
    """The default call in float32: error as the user sees it beside the error modulo the null
    space, and the checkerboard energy, per rule, storage and mask."""
    note = (
        "The default call of each rule in float32 on 8- and 16-bit codes and float32 normals (`precision.py`): "
        "`user` is the RMSE after removing only the mean (height range 1), `null` the RMSE "
        "modulo the null space (unmasked only), `checker` the RMS offset of the parity classes "
        "(from the least-curvature offsets under a mask or a rule that does not wrap around) "
        "and `limit` the most the slopes justify; `warned`: a `CheckerboardWarning`.\n\n"
    )
    header = [
        "surface",
        "discretization",
        "storage",
        "mask",
        "method",
        "user",
        "null",
        "checker",
        "limit",
        "warned",
        "iterations",
    ]
    body = [
        [
            r["surface"],
            r["disc"],
            "float32" if r["bits"] == "float" else f"{r['bits']}-bit",
            "disk" if r["masked"] == "True" else "—",
            r["method"],
            _sci(_number(r["rmse_user"])),
            _sci(_number(r["rmse_null"])),
            _sci(_number(r["checkerboard"])),
            _sci(_number(r["checkerboard_limit"])),
            "yes" if r["warned"] == "True" else "no",
            r["iterations"],
        ]
        for r in rows
    ]
    return note + _markdown(header, body)
