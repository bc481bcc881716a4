"""Identification suite: does `identify` tell how a normal map was made?

    python benchmarks/identify.py --quick            # about six minutes: results/identify/quick/
    python benchmarks/identify.py --full             # every combination: results/identify/full/
    python benchmarks/identify.py --quick --out DIR

Five studies, one run (see benchmarks/README.md, "Identification suite"):

1. **grid**: normal maps made by every maker (the seed's tool, `numpy.gradient`, and each scheme
   with each boundary rule it has), in the OpenGL and DirectX conventions, truncated or rounded
   to 8 or 16 bits, of analytic surfaces and textures at square, odd and non-square sizes.
   `identify` reads the codes; each setting it returns (convention, scheme, boundary class,
   rounding) is scored right or wrong against the maker's, with its confidence.
2. **height**: for a subset, the Pearson correlation with the true heights of the reconstruction
   with (a) the identified settings, (b) the old default (centred, wrap-around, truncating decoder,
   convention known), (c) the true settings and (d) Frankot-Chellappa.
3. **explained**: for each map whose scheme or boundary `identify` got wrong, a height whose map
   gives back its bytes (`Consistent`, float64) under the maker's operator and under the
   identified one, and the share of pixels each gives back, counted by re-encoding. Where the
   identified operator gives back every byte, the map cannot tell the two operators apart.
4. **cost**: `identify` on one large 8-bit map against a jitted `rfft2` + `irfft2` pair of the
   same size, in the same process.

The scale σ cannot be told from normals and is never scored; the x sign (which no data can tell:
the map of ``-h`` under both signs flipped is the same map) is given to `identify` as the maker's
(its `x_sign` prior), so that the convention scored is what the data can tell.
"""

from __future__ import annotations

import csv
import dataclasses
import datetime
import hashlib
import json
import os
import platform
import subprocess
import sys
import time
import warnings
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import suite_options  # noqa: E402
import tables  # noqa: E402
from cases import SURFACES, Unavailable  # noqa: E402

import heightrecon as hr  # noqa: E402
from heightrecon import surfaces as analytic_surfaces  # noqa: E402
from heightrecon._identify import SCHEMES, identify  # noqa: E402
from heightrecon.baselines import frankot_chellappa, pixel_gradients  # noqa: E402
from heightrecon.conventions import Convention, as_convention  # noqa: E402

#: The scale of every map (the seed's, Section 2.5): σ on the raw differences.
SCALE = 4.0
#: A setting reported at this confidence or above and wrong counts as "confident and wrong".
CONFIDENT = 0.9
#: The module's own threshold (`heightrecon._identify.CONFIDENT`): below it, `notes` say "pass it".
TOLD = 0.5
SETTINGS = ("convention", "scheme", "boundary", "rounding")
CONVENTIONS = ("opengl", "directx")
ENCODINGS = ((8, "truncate"), (8, "round"), (16, "truncate"), (16, "round"))

#: The makers, in table order: (maker, boundary it was made with).
SMOOTHED = ("sobel", "scharr", "prewitt")
CENTRED_RULES = ("wrap", "extrapolate", "duplicate", "free")
CELLS: tuple[tuple[str, str], ...] = (
    ("seed", "wrap"),
    ("numpy.gradient", "extrapolate"),
    *(("one-sided", b) for b in ("wrap", "extrapolate", "free")),
    *(("centred", b) for b in CENTRED_RULES),
    *((s, b) for s in SMOOTHED for b in CENTRED_RULES),
    ("spectral", "wrap"),
)
MAKERS = ("seed", "numpy.gradient", "one-sided", "centred", *SMOOTHED, "spectral")

#: Analytic surfaces made at each shape from their formulas (non-square included); the others
#: (textures) are cropped from their file.
ANALYTIC = {
    "sinusoid": analytic_surfaces.sinusoid,
    "gaussian-bumps": analytic_surfaces.gaussian_bumps,
    "peaks": analytic_surfaces.peaks,
    "cone": analytic_surfaces.cone,
    "sphere-cap": analytic_surfaces.sphere_cap,
    "vase": analytic_surfaces.vase,
}


@dataclasses.dataclass(frozen=True)
class Plan:
    surfaces: tuple[str, ...]
    shapes: tuple[tuple[int, int], ...]  # (H, W)
    balanced: bool  # quick: a balanced fraction of conventions x encodings; full: all of them
    height_surfaces: tuple[str, ...]
    height_shape: tuple[int, int]
    height_cells: tuple[tuple[str, str], ...]
    cost_size: int


#: The height study's makers in quick mode: each maker once, its boundaries spread over them.
QUICK_HEIGHT_CELLS = (
    ("seed", "wrap"),
    ("numpy.gradient", "extrapolate"),
    ("one-sided", "free"),
    ("centred", "duplicate"),
    ("sobel", "wrap"),
    ("scharr", "extrapolate"),
    ("prewitt", "free"),
    ("spectral", "wrap"),
)

PLANS = {
    "quick": Plan(
        ("sinusoid", "gaussian-bumps", "author-bricks", "skimage-brick"),
        ((64, 64), (97, 80)),
        True,
        ("gaussian-bumps", "author-bricks"),
        (64, 64),
        QUICK_HEIGHT_CELLS,
        2048,  # the size of the target (≤ 10 FFT pairs)
    ),
    "full": Plan(
        ("sinusoid", "gaussian-bumps", "peaks", "author-bricks", "skimage-brick", "skimage-gravel"),
        ((64, 64), (97, 80), (256, 200), (512, 512)),
        False,
        ("gaussian-bumps", "author-bricks"),
        (97, 80),
        CELLS,
        2048,
    ),
}


# --------------------------------------------------------------------------------------------
# The truth of each maker


def true_scheme(maker: str) -> str:
    return "centred" if maker in ("seed", "numpy.gradient") else maker


def boundary_class(maker: str, boundary: str) -> str:
    """The boundary `identify` should report for a map made with `boundary`: a rule whose
    boundary derivative duplicates its neighbour's (centred duplicate and free; one-sided
    extrapolate and free) is read exactly by "free"; so is Sobel's Eq 10, which no edge test
    tells from the other rules (its taps vanish at the Nyquist frequency)."""
    if boundary == "wrap":
        return "wrap"
    if boundary == "extrapolate" and true_scheme(maker) not in ("one-sided", "sobel"):
        return "extrapolate"
    return "free"


def boundary_right(maker: str, boundary: str, found: str) -> bool:
    """Whether `found` is right for a map made with `boundary`: its class, or for a Sobel map
    made with Eq 10 that rule itself (told when the scheme is read as another smoothed one)."""
    if true_scheme(maker) == "sobel" and boundary == "extrapolate":
        return found in ("free", "extrapolate")
    return found == boundary_class(maker, boundary)


def maker_convention(maker: str, name: str) -> Convention:
    return as_convention("seed" if maker == "seed" else name)


def maker_disc(maker: str, boundary: str, convention: Convention) -> hr.Discretization:
    if maker == "seed":
        disc = hr.seed_example()
        assert convention.discretization("centred", "wrap", SCALE) == disc
        return disc
    return convention.discretization(true_scheme(maker), boundary, SCALE)


def numpy_gradient_normals(heights: np.ndarray, disc: hr.Discretization) -> np.ndarray:
    """Normals of `numpy.gradient` slopes (spacing 1, one-sided at the edges): the centred rule
    with Eq 10 at the edges; σ = 2·SCALE on np.gradient's half-differences is SCALE on raw ones."""
    sigma = 2 * SCALE
    p = sigma * np.gradient(heights, axis=-1)
    q = sigma * np.gradient(heights, axis=-2) * (-1.0 if disc.y_up else 1.0)
    return np.asarray(hr.normals_from_slopes(jnp.asarray(p), jnp.asarray(q), disc))


def make_normals(maker: str, disc: hr.Discretization, heights: np.ndarray) -> np.ndarray:
    """Canonical unit normals (x, y, z) of a batch of heights ``(S, H, W)``."""
    if maker == "numpy.gradient":
        return numpy_gradient_normals(heights, disc)
    return np.asarray(hr.normals_from_height(jnp.asarray(heights), disc))


def load_surface(name: str, shape: tuple[int, int]) -> np.ndarray:
    """Heights in [0, 1] (float64) of `shape`: analytic ones from their formula at that shape,
    the others cropped from their source (as `cases.SURFACES` crops them)."""
    height, width = shape
    if name in ANALYTIC:
        h = np.asarray(ANALYTIC[name](shape), np.float64)
        return (h - h.min()) / (h.max() - h.min())
    h = SURFACES[name][1](max(shape))
    if h.shape[0] < height or h.shape[1] < width:
        raise Unavailable(f"{name} is {h.shape}, smaller than {shape}")
    return np.ascontiguousarray(h[:height, :width])


# --------------------------------------------------------------------------------------------
# Study 1: the grid


def design(plan: Plan, cell_index: int, shape_index: int, surface_index: int, maker: str):
    """(convention name, [(bits, rounding), ...]) of one cell, shape and surface."""
    if maker == "seed":
        return "seed", [(8, "truncate")]
    if not plan.balanced:
        return None, list(ENCODINGS)
    convention = CONVENTIONS[(cell_index + shape_index) % 2]
    k = (cell_index + surface_index) % 4
    return convention, [ENCODINGS[k], ENCODINGS[(k + 2) % 4]]


def encode(normals: np.ndarray, convention: Convention, bits: int, rounding: str) -> np.ndarray:
    stored = convention.axes_to_channels(normals)
    return np.asarray(hr.encode(jnp.asarray(stored), bits=bits, rounding=rounding))


def score(ident, truth: dict, maker: str | None = None, boundary: str | None = None) -> dict:
    found = {
        "convention": ident.convention,
        "scheme": ident.scheme,
        "boundary": ident.boundary,
        "rounding": ident.rounding,
    }
    row = {}
    for setting in SETTINGS:
        right = found[setting] == truth[setting]
        if setting == "boundary" and maker is not None and boundary is not None:
            right = boundary_right(maker, boundary, found[setting])
        confidence = float(ident.confidence.get(setting, float("nan")))
        row[f"found_{setting}"] = found[setting].name if setting == "convention" else found[setting]
        row[f"right_{setting}"] = int(right)
        row[f"conf_{setting}"] = round(confidence, 4)
        row[f"confident_wrong_{setting}"] = int(confidence >= CONFIDENT and not right)
        row[f"told_wrong_{setting}"] = int(confidence >= TOLD and not right)
    row["right_all"] = int(all(row[f"right_{s}"] for s in SETTINGS))
    row["confident_wrong"] = int(any(row[f"confident_wrong_{s}"] for s in SETTINGS))
    row["overall"] = round(float(ident.overall), 4)
    row["explained"] = int(ident.explained)
    row["relative_residual"] = round(float(ident.relative_residual), 5)
    return row


class Normals:
    """Canonical normals per (shape, maker, boundary, convention) for every surface of the plan,
    made in one batch (one compile per discretization and shape)."""

    def __init__(self, heights: dict[tuple[int, int], np.ndarray]):
        self.heights = heights  # shape -> (S, H, W)
        self._cache: dict = {}

    def __call__(self, shape, maker, boundary, convention: Convention) -> np.ndarray:
        key = (shape, maker, boundary, convention)
        if key not in self._cache:
            disc = maker_disc(maker, boundary, convention)
            self._cache[key] = make_normals(maker, disc, self.heights[shape])
        return self._cache[key]


def grid(plan: Plan, normals: Normals, names: list[str], echo=print) -> list[dict]:
    rows = []
    for j, shape in enumerate(plan.shapes):
        for i, (maker, boundary) in enumerate(CELLS):
            for k, surface in enumerate(names):
                convention_name, encodings = design(plan, i, j, k, maker)
                conventions = CONVENTIONS if convention_name is None else (convention_name,)
                for name in conventions:
                    convention = maker_convention(maker, name)
                    made = normals(shape, maker, boundary, convention)[k]
                    for bits, rounding in encodings:
                        codes = encode(made, convention, bits, rounding)
                        truth = {
                            "convention": convention,
                            "scheme": true_scheme(maker),
                            "boundary": boundary_class(maker, boundary),
                            "rounding": rounding,
                        }
                        start = time.perf_counter()
                        ident = identify(codes, x_sign=convention.sign(0))
                        seconds = time.perf_counter() - start
                        rows.append(
                            {
                                "surface": surface,
                                "kind": SURFACES[surface][0],
                                "height": shape[0],
                                "width": shape[1],
                                "maker": maker,
                                "maker_boundary": boundary,
                                "convention": convention.name,
                                "bits": bits,
                                "rounding": rounding,
                                "true_scheme": truth["scheme"],
                                "true_boundary": truth["boundary"],
                                **score(ident, truth, maker, boundary),
                                "seconds": round(seconds, 4),
                                "notes": " | ".join(ident.notes[:-1]),  # the last note is always the scale's
                            }
                        )
        echo(f"  grid {shape[0]}x{shape[1]}: {len(rows)} maps so far", flush=True)
    return rows


def seed_default_prior(plan: Plan, normals: Normals, names: list[str]) -> list[dict]:
    """The seed's maps read with identify's default prior x_sign=+1: the map of -h in OpenGL."""
    out = []
    seed = as_convention("seed")
    for shape in plan.shapes:
        for k, surface in enumerate(names):
            codes = encode(normals(shape, "seed", "wrap", seed)[k], seed, 8, "truncate")
            ident = identify(codes)
            out.append({"surface": surface, "shape": f"{shape[0]}x{shape[1]}", "convention": ident.convention.name})
    return out


# --------------------------------------------------------------------------------------------
# Study 2: heights


def _pearson(a, b) -> float:
    a, b = np.ravel(np.asarray(a, np.float64)), np.ravel(np.asarray(b, np.float64))
    ok = np.isfinite(a) & np.isfinite(b)
    if ok.sum() < 3 or np.std(a[ok]) == 0:
        return float("nan")
    return float(np.corrcoef(a[ok], b[ok])[0, 1])


def _reconstruct(codes, convention: Convention, disc: hr.Discretization, rounding: str, bits: int):
    decoded = convention.channels_to_axes(np.asarray(hr.decode(jnp.asarray(codes), rounding=rounding)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            return np.asarray(hr.reconstruct(jnp.asarray(decoded), disc, bits=bits).height), ""
        except (ValueError, hr.NotConvergedError) as why:
            return None, f"{type(why).__name__}: {str(why)[:80]}"


def heights_study(plan: Plan, normals: Normals, names: list[str], echo=print) -> list[dict]:
    rows = []
    shape = plan.height_shape
    shape_index = plan.shapes.index(shape)
    bits = 8
    for maker, boundary in plan.height_cells:
        i = CELLS.index((maker, boundary))
        rounding = "truncate" if maker == "seed" else "round"
        for surface in plan.height_surfaces:
            if surface not in names:
                continue
            k = names.index(surface)
            convention_name, _ = design(plan, i, shape_index, k, maker)
            convention = maker_convention(maker, convention_name or CONVENTIONS[i % 2])
            truth = normals.heights[shape][k]
            codes = encode(normals(shape, maker, boundary, convention)[k], convention, bits, rounding)
            ident = identify(codes, x_sign=convention.sign(0))
            true_disc = maker_disc(maker, boundary, convention)
            found_rounding = ident.rounding or rounding
            a, note_a = _reconstruct(codes, ident.convention, ident.discretization(SCALE), found_rounding, bits)
            default = convention.discretization("centred", "wrap", SCALE)
            b, note_b = _reconstruct(codes, convention, default, "truncate", bits)
            c, note_c = _reconstruct(codes, convention, true_disc, rounding, bits)
            # What `heightrecon height` decides with no options: the identified operator and rule
            # (the smallest residual, whatever its confidence), the identified rounding where it
            # is confident, else the seed's truncation.
            decided = ident.convention.discretization(ident.scheme, ident.boundary, SCALE)
            decided_rounding = ident.rounding if ident.rounding and ident.confident("rounding") else "truncate"
            e, note_e = _reconstruct(codes, ident.convention, decided, decided_rounding, bits)
            decoded = convention.channels_to_axes(np.asarray(hr.decode(jnp.asarray(codes), rounding=rounding)))
            d = np.asarray(frankot_chellappa(*pixel_gradients(jnp.asarray(decoded), true_disc)))
            rows.append(
                {
                    "maker": maker,
                    "maker_boundary": boundary,
                    "surface": surface,
                    "height": shape[0],
                    "width": shape[1],
                    "convention": convention.name,
                    "bits": bits,
                    "rounding": rounding,
                    "identified": f"{ident.convention.name} {ident.scheme}/{ident.boundary} {ident.rounding}",
                    "r_identified": _pearson(a, truth) if a is not None else float("nan"),
                    "decided": f"{decided.scheme}/{decided.boundary} {decided_rounding}",
                    "r_decided": _pearson(e, truth) if e is not None else float("nan"),
                    "r_old_default": _pearson(b, truth) if b is not None else float("nan"),
                    "r_true": _pearson(c, truth) if c is not None else float("nan"),
                    "r_frankot_chellappa": _pearson(d, truth),
                    "notes": " | ".join(n for n in (note_a, note_b, note_c, note_e) if n),
                }
            )
        echo(f"  heights {maker}/{boundary}", flush=True)
    return rows


# --------------------------------------------------------------------------------------------
# Study 4: the misses, explained?

#: The most steps `Consistent` takes to find a height whose map is a missed map's bytes.
EXPLAIN_STEPS = 400


def _share_given_back(codes, convention: Convention, disc: hr.Discretization, bits: int, rounding: str):
    """The share of pixels whose bytes `codes` the height `Consistent` finds under `disc` (float64,
    at most `EXPLAIN_STEPS` steps, every pixel asked) gives back, stored by `rounding`: counted
    here from the forward model and the encoder, not from the method's own report."""
    with jax.enable_x64(True):
        decoded = convention.channels_to_axes(np.asarray(hr.decode(jnp.asarray(codes), rounding=rounding), np.float64))
        method = hr.Consistent(max_steps=EXPLAIN_STEPS, fraction=1.0)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            h = hr.reconstruct(jnp.asarray(decoded), disc, method, bits=bits, rounding=rounding).height
        again = encode(np.asarray(hr.normals_from_height(h, disc)), convention, bits, rounding)
    return float(np.mean(np.all(again == codes, axis=-1)))


def explained_study(rows: list[dict], normals: Normals, names: list[str], echo=print) -> list[dict]:
    """For each map whose scheme or boundary `identify` got wrong: the share of its pixels whose
    bytes a height gives back under the maker's operator and under the identified one. Where the
    identified operator gives back every byte, no measurement of the map can tell the two apart."""
    out = []
    for row in rows:
        if row["right_scheme"] and row["right_boundary"]:
            continue
        shape = (row["height"], row["width"])
        convention = maker_convention(row["maker"], row["convention"])
        made = normals(shape, row["maker"], row["maker_boundary"], convention)[names.index(row["surface"])]
        codes = encode(made, convention, row["bits"], row["rounding"])
        true_disc = maker_disc(row["maker"], row["maker_boundary"], convention)
        found_disc = convention.discretization(row["found_scheme"], row["found_boundary"], SCALE)
        true_share = _share_given_back(codes, convention, true_disc, row["bits"], row["rounding"])
        found_share = _share_given_back(codes, convention, found_disc, row["bits"], row["rounding"])
        out.append(
            {
                **{key: row[key] for key in ("surface", "height", "width", "maker", "maker_boundary", "convention")},
                **{key: row[key] for key in ("bits", "rounding", "found_scheme", "found_boundary", "conf_scheme")},
                "reencoded_true": true_share,
                "reencoded_identified": found_share,
                "identified_explains_all": int(found_share == 1.0),
            }
        )
        echo(
            f"  explained {row['maker']}/{row['maker_boundary']} {row['surface']} {shape[0]}x{shape[1]} "
            f"{row['rounding']}: true {true_share:.4f}, identified {found_share:.4f}",
            flush=True,
        )
    return out


# --------------------------------------------------------------------------------------------
# Study 3: cost


def _best(function, repeats: int) -> tuple[float, list[float]]:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(function())
        times.append(time.perf_counter() - start)
    return min(times), times


def cost_study(plan: Plan) -> list[dict]:
    n = plan.cost_size
    heights = np.asarray(analytic_surfaces.gaussian_bumps((n, n)), np.float64)
    pair = jax.jit(lambda x: jnp.fft.irfft2(jnp.fft.rfft2(x), s=x.shape))
    x = jnp.asarray(np.random.default_rng(0).standard_normal((n, n)), jnp.float32)
    jax.block_until_ready(pair(x))
    rows = []
    for maker, boundary, name, rounding in (
        ("seed", "wrap", "seed", "truncate"),
        ("sobel", "extrapolate", "opengl", "round"),
    ):
        convention = maker_convention(maker, name)
        made = make_normals(maker, maker_disc(maker, boundary, convention), heights[None])[0]
        codes = encode(made, convention, 8, rounding)
        identify(codes, x_sign=convention.sign(0))  # warm-up: compiles
        identify_times, fft_times = [], []
        for _ in range(3):  # alternate, so that a slow phase of the shared machine hits both
            identify_times += _best(lambda codes=codes, c=convention: identify(codes, x_sign=c.sign(0)), 1)[1]
            fft_times += _best(lambda: pair(x), 5)[1]
        ident = identify(codes, x_sign=convention.sign(0))
        fft = min(fft_times)
        rows.append(
            {
                "size": f"{n}x{n}",
                "maker": f"{maker}/{boundary}",
                "identified": f"{ident.convention.name} {ident.scheme}/{ident.boundary} {ident.rounding}"
                f" (scheme conf {ident.confidence['scheme']:.2f})",
                "identify_second_call_s": identify_times[0],
                "identify_best_s": min(identify_times),
                "fft_pair_best_s": fft,
                "ratio_second_call": identify_times[0] / fft,
                "ratio_best": min(identify_times) / fft,
            }
        )
    return rows


# --------------------------------------------------------------------------------------------
# Tables


Table = tuple[list[str], list[list]]


def _fmt(value) -> str:
    if isinstance(value, float):
        if not np.isfinite(value):
            return "n/a"
        return f"{value:.4f}" if abs(value) < 10 else f"{value:.1f}"
    return str(value)


def markdown(table: Table) -> str:
    headers, rows = table
    return tables.markdown(headers, ([_fmt(v) for v in row] for row in rows)) + "\n"


def _pct(right: int, n: int) -> str:
    return f"{100 * right / n:.0f}% ({right}/{n})" if n else "n/a"


def scheme_confusion(rows) -> Table:
    headers = ["maker \\ identified", *SCHEMES, "right"]
    out = []
    for maker in MAKERS:
        mine = [r for r in rows if r["maker"] == maker]
        if not mine:
            continue
        counts = [sum(r["found_scheme"] == s for r in mine) for s in SCHEMES]
        out.append([maker, *counts, _pct(sum(r["right_scheme"] for r in mine), len(mine))])
    return headers, out


def boundary_confusion(rows) -> Table:
    headers = ["maker rule (truth) \\ identified", "wrap", "extrapolate", "free", "right"]
    groups = [
        ("one-sided wrap (wrap)", lambda r: r["maker"] == "one-sided" and r["maker_boundary"] == "wrap"),
        ("one-sided extrapolate (free)", lambda r: r["maker"] == "one-sided" and r["maker_boundary"] == "extrapolate"),
        ("one-sided free (free)", lambda r: r["maker"] == "one-sided" and r["maker_boundary"] == "free"),
    ]
    for rule in CENTRED_RULES:
        groups.append(
            (
                f"centred family {rule} ({boundary_class('centred', rule)})",
                lambda r, rule=rule: r["maker"] in ("centred", *SMOOTHED) and r["maker_boundary"] == rule,
            )
        )
    groups += [
        ("seed (wrap)", lambda r: r["maker"] == "seed"),
        ("numpy.gradient (extrapolate)", lambda r: r["maker"] == "numpy.gradient"),
        ("spectral (wrap)", lambda r: r["maker"] == "spectral"),
    ]
    out = []
    for label, keep in groups:
        mine = [r for r in rows if keep(r)]
        if mine:
            counts = [sum(r["found_boundary"] == b for r in mine) for b in ("wrap", "extrapolate", "free")]
            out.append([label, *counts, _pct(sum(r["right_boundary"] for r in mine), len(mine))])
    return headers, out


def accuracy_table(rows) -> Table:
    headers = [
        "setting",
        "accuracy",
        "mean confidence",
        f"confident (≥{CONFIDENT}) and wrong",
        f"told (≥{TOLD}) and wrong",
        f"right but < {TOLD}",
    ]
    out = []
    for s in SETTINGS:
        right = sum(r[f"right_{s}"] for r in rows)
        out.append(
            [
                s,
                _pct(right, len(rows)),
                float(np.mean([r[f"conf_{s}"] for r in rows])),
                sum(r[f"confident_wrong_{s}"] for r in rows),
                sum(r[f"told_wrong_{s}"] for r in rows),
                sum(r[f"right_{s}"] and r[f"conf_{s}"] < TOLD for r in rows),
            ]
        )
    out.append(
        [
            "all four",
            _pct(sum(r["right_all"] for r in rows), len(rows)),
            float(np.mean([r["overall"] for r in rows])),
            sum(r["confident_wrong"] for r in rows),
            "",
            "",
        ]
    )
    out.append(["explained", _pct(sum(r["explained"] for r in rows), len(rows)), "", "", "", ""])
    return headers, out


def split_table(rows) -> Table:
    headers = ["kind", "bits", "maps", *SETTINGS, "all four", "confident and wrong", "explained"]
    out = []
    for kind in sorted({r["kind"] for r in rows}):
        for bits in (8, 16):
            mine = [r for r in rows if r["kind"] == kind and r["bits"] == bits]
            if not mine:
                continue
            n = len(mine)
            out.append(
                [
                    kind,
                    bits,
                    n,
                    *(_pct(sum(r[f"right_{s}"] for r in mine), n) for s in SETTINGS),
                    _pct(sum(r["right_all"] for r in mine), n),
                    sum(r["confident_wrong"] for r in mine),
                    _pct(sum(r["explained"] for r in mine), n),
                ]
            )
    return headers, out


def cell_table(rows) -> Table:
    headers = [
        "maker/boundary",
        "maps",
        "scheme",
        "mean scheme conf",
        "boundary",
        "mean boundary conf",
        "all four",
        "confident and wrong",
        "most found (scheme/boundary)",
    ]
    out = []
    for maker, boundary in CELLS:
        mine = [r for r in rows if r["maker"] == maker and r["maker_boundary"] == boundary]
        if not mine:
            continue
        found: dict[str, int] = {}
        for r in mine:
            key = f"{r['found_scheme']}/{r['found_boundary']}"
            found[key] = found.get(key, 0) + 1
        top = ", ".join(f"{k} {v}" for k, v in sorted(found.items(), key=lambda kv: -kv[1])[:2])
        n = len(mine)
        out.append(
            [
                f"{maker}/{boundary}",
                n,
                _pct(sum(r["right_scheme"] for r in mine), n),
                float(np.mean([r["conf_scheme"] for r in mine])),
                _pct(sum(r["right_boundary"] for r in mine), n),
                float(np.mean([r["conf_boundary"] for r in mine])),
                _pct(sum(r["right_all"] for r in mine), n),
                sum(r["confident_wrong"] for r in mine),
                top,
            ]
        )
    return headers, out


def confident_wrong_table(rows, limit: int = 20) -> Table:
    headers = ["surface", "H×W", "maker/boundary", "convention", "bits", "rounding", "wrong (found, confidence)"]
    out = []
    for r in rows:
        if not r["confident_wrong"]:
            continue
        wrong = [f"{s} {r[f'found_{s}']} ({r[f'conf_{s}']:.2f})" for s in SETTINGS if r[f"confident_wrong_{s}"]]
        out.append(
            [
                r["surface"],
                f"{r['height']}×{r['width']}",
                f"{r['maker']}/{r['maker_boundary']}",
                r["convention"],
                r["bits"],
                r["rounding"],
                "; ".join(wrong),
            ]
        )
    return headers, out[:limit]


def height_table(rows) -> Table:
    headers = [
        "maker/boundary",
        "surface",
        "convention",
        "rounding",
        "identified",
        "r identified",
        "heightrecon height decides",
        "r decided",
        "r old default",
        "r true",
        "r Frankot–Chellappa",
        "decided within 1e-4 of true",
    ]
    out = [
        [
            f"{r['maker']}/{r['maker_boundary']}",
            r["surface"],
            r["convention"],
            r["rounding"],
            r["identified"],
            r["r_identified"],
            r["decided"],
            r["r_decided"],
            r["r_old_default"],
            r["r_true"],
            r["r_frankot_chellappa"],
            "yes" if r["r_decided"] >= r["r_true"] - 1e-4 else "no",
        ]
        for r in rows
    ]
    return headers, out


def _share(x: float) -> str:
    """A share in per cent, rounded down: only every pixel reads 100%."""
    return "100%" if x == 1.0 else f"{np.floor(x * 1e4) / 100:.2f}%"


def explained_table(rows) -> Table:
    headers = [
        "maker/boundary",
        "surface",
        "size",
        "stored",
        "identified",
        "scheme confidence",
        "bytes given back: maker's operator",
        "identified operator",
        "every byte under the identified",
    ]
    out = [
        [
            f"{r['maker']}/{r['maker_boundary']}",
            r["surface"],
            f"{r['height']}x{r['width']}",
            f"{r['bits']}-bit {r['rounding']}",
            f"{r['found_scheme']}/{r['found_boundary']}",
            r["conf_scheme"],
            _share(r["reencoded_true"]),
            _share(r["reencoded_identified"]),
            "yes" if r["identified_explains_all"] else "no",
        ]
        for r in rows
    ]
    return headers, out


def explained_summary(grid_rows, explained_rows) -> Table:
    """Accuracy of all four settings over every map, and over the maps that can be told: those
    no other operator explains byte for byte (the misses whose identified operator does are not)."""
    told_apart = [r for r in explained_rows if not r["identified_explains_all"]]
    undecidable = len(explained_rows) - len(told_apart)
    right = sum(r["right_all"] for r in grid_rows)
    headers = [
        "maps",
        "right (all four)",
        "misses",
        "misses explained byte for byte",
        "right on the maps that can be told",
    ]
    n = len(grid_rows)
    return headers, [[n, _pct(right, n), n - right, undecidable, _pct(right, n - undecidable)]]


def cost_table(rows) -> Table:
    headers = [
        "size",
        "map (maker)",
        "identified",
        "identify, 2nd call (s)",
        "identify, best (s)",
        "rfft2+irfft2 (s)",
        "ratio 2nd call",
        "ratio best",
        "target",
    ]
    out = [
        [
            r["size"],
            r["maker"],
            r["identified"],
            f"{r['identify_second_call_s']:.4f}",
            f"{r['identify_best_s']:.4f}",
            f"{r['fft_pair_best_s']:.4f}",
            f"{r['ratio_second_call']:.1f}",
            f"{r['ratio_best']:.1f}",
            "≤ 10",
        ]
        for r in rows
    ]
    return headers, out


def write_csv(path: Path, rows: list[dict]) -> None:
    if not rows:
        return
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def write_table(out: Path, name: str, table: Table) -> None:
    (out / "tables").mkdir(parents=True, exist_ok=True)
    (out / "tables" / f"{name}.md").write_text(markdown(table))
    headers, rows = table
    with (out / "tables" / f"{name}.csv").open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(headers)
        writer.writerows([[_fmt(v) for v in row] for row in rows])


# --------------------------------------------------------------------------------------------


#: The modules whose source decides what `identify` answers, hashed into the run's record.
SOURCES = ("heightrecon/_identify.py", "heightrecon/_interior.py")


def meta(mode: str) -> dict:
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    except OSError:
        commit = ""
    return {
        "suite": "identify",
        "mode": mode,
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "git_commit": commit,
        "cores": os.cpu_count(),
        "load_average_at_start": os.getloadavg(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "jax_backend": jax.default_backend(),
        "jax_enable_x64": bool(jax.config.jax_enable_x64),
        "numpy": np.__version__,
        "heightrecon": hr.__version__,
        # identify is young: the exact source measured (it may differ from the commit's).
        "identify_source_sha256": hashlib.sha256(b"".join((ROOT / name).read_bytes() for name in SOURCES)).hexdigest(),
        "identify_source_files": list(SOURCES),
        "identify_source_modified_in_worktree": bool(
            subprocess.run(
                ["git", "status", "--porcelain", *SOURCES], cwd=ROOT, capture_output=True, text=True
            ).stdout.strip()
        ),
    }


def main(argv=None) -> None:
    parser = suite_options.parser(
        __doc__, "identify", quick="small sizes, a balanced fraction", full="every combination, larger sizes"
    )
    args = parser.parse_args(argv)
    mode = suite_options.mode(args)
    plan = PLANS[mode]
    out = suite_options.folder(args, "identify")
    info = meta(mode)
    started = time.perf_counter()
    seconds = {}

    names, skipped = [], {}
    heights: dict = {}
    for name in plan.surfaces:
        try:
            loaded = [load_surface(name, shape) for shape in plan.shapes]
        except Unavailable as why:
            skipped[name] = str(why)
            print(f"  skipping {name}: {why}")
            continue
        names.append(name)
        for shape, h in zip(plan.shapes, loaded, strict=True):
            heights.setdefault(shape, []).append(h)
    heights = {shape: np.stack(hs) for shape, hs in heights.items()}
    normals = Normals(heights)

    # numpy.gradient is the centred rule with Eq 10 at the edges: check it against the forward model.
    shape = plan.shapes[0]
    check_disc = as_convention("opengl").discretization("centred", "extrapolate", SCALE)
    gradient_gap = float(
        np.abs(
            make_normals("numpy.gradient", check_disc, heights[shape])
            - make_normals("centred", check_disc, heights[shape])
        ).max()
    )

    print(f"== identify ({mode}): grid", flush=True)
    t = time.perf_counter()
    rows = grid(plan, normals, names)
    seed_prior = seed_default_prior(plan, normals, names)
    seconds["grid"] = round(time.perf_counter() - t, 1)
    print("== heights", flush=True)
    t = time.perf_counter()
    height_rows = heights_study(plan, normals, names)
    seconds["heights"] = round(time.perf_counter() - t, 1)
    print("== explained", flush=True)
    t = time.perf_counter()
    explained_rows = explained_study(rows, normals, names)
    seconds["explained"] = round(time.perf_counter() - t, 1)
    print("== cost", flush=True)
    t = time.perf_counter()
    cost_rows = cost_study(plan)
    seconds["cost"] = round(time.perf_counter() - t, 1)

    tables = {
        "identify_scheme_confusion": scheme_confusion(rows),
        "identify_boundary_confusion": boundary_confusion(rows),
        "identify_accuracy": accuracy_table(rows),
        "identify_by_kind_bits": split_table(rows),
        "identify_by_maker": cell_table(rows),
        "identify_confident_wrong": confident_wrong_table(rows),
        "identify_heights": height_table(height_rows),
        "identify_explained": explained_table(explained_rows),
        "identify_explained_summary": explained_summary(rows, explained_rows),
        "identify_cost": cost_table(cost_rows),
    }
    titles = {
        "identify_scheme_confusion": "Scheme: maker (rows) × identified (columns), maps",
        "identify_boundary_confusion": "Boundary: maker's rule (the class `identify` should report) × identified",
        "identify_accuracy": "Accuracy per setting",
        "identify_by_kind_bits": "Accuracy by surface kind and bit depth",
        "identify_by_maker": "Accuracy per maker and boundary rule",
        "identify_confident_wrong": f"Confident (≥ {CONFIDENT}) and wrong: the maps (first 20)",
        "identify_heights": "Height correlation with the truth (Pearson r), 8-bit",
        "identify_explained": "The misses: bytes a height gives back under each operator (Consistent, float64)",
        "identify_explained_summary": "Accuracy on the maps that can be told",
        "identify_cost": "Cost: identify against one rfft2+irfft2 pair (float32), same process",
    }
    write_csv(out / "identify.csv", rows)
    write_csv(out / "heights.csv", height_rows)
    write_csv(out / "cost.csv", cost_rows)
    write_csv(out / "explained.csv", explained_rows)
    document = [f"# identify ({mode}): {len(rows)} maps\n"]
    for name, table in tables.items():
        write_table(out, name, table)
        document.append(f"## {titles[name]}\n\n{markdown(table)}")
    opengl = sum(p["convention"] == "opengl" for p in seed_prior)
    document.append(
        f"Seed maps read with the default prior x_sign=+1: {opengl}/{len(seed_prior)} identified as "
        "opengl (the map of -h; the grid passes the maker's x sign).\n"
    )
    text = "\n".join(document)
    (out / "tables.md").write_text(text)
    print()
    print(text)

    info.update(
        {
            "maps": len(rows),
            "surfaces": names,
            "skipped": skipped,
            "shapes": [list(s) for s in plan.shapes],
            "scale": SCALE,
            "confident_threshold": CONFIDENT,
            "numpy_gradient_vs_centred_extrapolate_max_normal_gap": gradient_gap,
            "seed_default_prior": seed_prior,
            "seconds": seconds,
            "wall_seconds": round(time.perf_counter() - started, 1),
            "load_average_at_end": os.getloadavg(),
        }
    )
    (out / "meta.json").write_text(json.dumps(info, indent=1) + "\n")
    print(f"wrote {out}; wall {info['wall_seconds']:.0f} s ({seconds})", flush=True)
    from run import IDENTIFY_TABLES, update_identify_tables

    if (out / "tables").resolve() == IDENTIFY_TABLES.resolve():
        update_identify_tables()  # the report's identification tables are these
        print("updated the identification tables of paper/report.md", flush=True)


if __name__ == "__main__":
    main()
