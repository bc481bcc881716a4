"""The benchmark's height fields and how their normal maps are made.

Every height field is a float64 array in ``[0, 1]``: analytic surfaces and the elevation model are
rescaled to that range, textures are their grey level ``/ 255`` (so an RMSE times 255 is in grey
levels, the unit of the seed's brick example).
"""

from __future__ import annotations

import dataclasses
import zlib

import jax.numpy as jnp
import numpy as np

import heightrecon as hr
from heightrecon import surfaces
from heightrecon._cells import reencodes
from heightrecon.data import bricks_paths
from heightrecon.io import read_image


class Unavailable(Exception):
    """A surface whose optional dependency is not installed."""


def _rescaled(h) -> np.ndarray:
    h = np.asarray(h, dtype=np.float64)
    return (h - h.min()) / (h.max() - h.min())


def _crop(h: np.ndarray, size: int) -> np.ndarray:
    return h[:size, :size]


def author_bricks(size: int) -> np.ndarray:
    """The seed author's brick texture as heights: the intensity of Section 2.5."""
    texture, _ = bricks_paths()
    return _crop(np.asarray(hr.intensity(read_image(texture)), dtype=np.float64), size)


def _skimage(name: str):
    def load(size: int) -> np.ndarray:
        try:
            import skimage.data
        except ImportError as error:
            raise Unavailable("scikit-image is not installed (pip install 'heightrecon[bench]')") from error
        return _crop(np.asarray(getattr(skimage.data, name)(), dtype=np.float64) / 255, size)

    return load


def jacksboro(size: int) -> np.ndarray:
    """The Jacksboro fault elevation model that matplotlib ships (344 × 403, 3 arc-second grid)."""
    from matplotlib import cbook

    with cbook.get_sample_data("jacksboro_fault_dem.npz") as data:
        elevation = data["elevation"]
    return _rescaled(_crop(elevation.astype(np.float64), size))


def _analytic(function):
    return lambda size: _rescaled(function((size, size)))


#: name -> (kind, loader(size) -> heights)
SURFACES = {
    "sinusoid": ("analytic", _analytic(surfaces.sinusoid)),
    "gaussian-bumps": ("analytic", _analytic(surfaces.gaussian_bumps)),
    "peaks": ("analytic", _analytic(surfaces.peaks)),
    "cone": ("analytic", _analytic(surfaces.cone)),
    "sphere-cap": ("analytic", _analytic(surfaces.sphere_cap)),
    "vase": ("analytic", _analytic(surfaces.vase)),
    "author-bricks": ("texture", author_bricks),
    "skimage-brick": ("texture", _skimage("brick")),
    "skimage-gravel": ("texture", _skimage("gravel")),
    "skimage-grass": ("texture", _skimage("grass")),
    "jacksboro-dem": ("elevation", jacksboro),
}


def _disc(scheme: str, boundary: str) -> hr.Discretization:
    # The seed's scale and conventions (Section 2.5); centred/wrap is `seed_example()` itself.
    return hr.Discretization(scheme, boundary, 4.0, left_handed=True, y_axis="up")


#: Every scheme and boundary rule (Section 2.4, plus the free boundary).
DISCRETIZATIONS = {
    f"{scheme}/{boundary}": _disc(scheme, boundary)
    for scheme, boundaries in (
        ("one-sided", ("wrap", "extrapolate", "free")),
        ("centred", ("wrap", "extrapolate", "duplicate", "free")),
    )
    for boundary in boundaries
}
SEED_DISC = "centred/wrap"

#: (bits, rounding); bits 0 is an unquantized float map.
ENCODINGS = ((0, "none"), (8, "truncate"), (8, "round"), (16, "truncate"), (16, "round"))


@dataclasses.dataclass(frozen=True)
class Case:
    """One normal map: a surface, a discretization, a storage rule and added noise."""

    study: str
    surface: str
    size: int
    disc: str
    bits: int
    rounding: str
    noise: float


@dataclasses.dataclass(frozen=True)
class Map:
    """A made normal map: what a reader of the file gets, and what the solvers are given."""

    truth: np.ndarray
    normals: np.ndarray  # decoded unit normals (what every solver is given)
    codes: np.ndarray | None  # the stored colour codes, None for a float map


def make_map(case: Case, truth: np.ndarray) -> Map:
    """Normals of `truth` (Eq 4/6), plus Gaussian noise of std `noise` on each component
    (renormalized, z kept positive), stored at `bits` with `rounding` and decoded to match."""
    disc = DISCRETIZATIONS[case.disc]
    normals = np.asarray(hr.normals_from_height(jnp.asarray(truth), disc))
    if case.noise > 0:
        key = repr((case.surface, case.size, case.disc, case.bits, case.rounding, case.noise))
        rng = np.random.default_rng(zlib.crc32(key.encode()))
        normals = normals + rng.normal(scale=case.noise, size=normals.shape)
        normals[..., 2] = np.maximum(normals[..., 2], 1e-3)
        normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    if case.bits == 0:
        return Map(truth, normals, None)
    codes = np.asarray(hr.encode(jnp.asarray(normals), bits=case.bits, rounding=case.rounding))
    decoded = np.asarray(hr.decode(codes, bits=case.bits, rounding=case.rounding))
    return Map(truth, decoded, codes)


@dataclasses.dataclass(frozen=True)
class StudyMap:
    """A smooth surface's 8-bit truncated map under wrap-around at the seed's σ = 4 (left-handed,
    y up), as the design studies of `Consistent` (`prior_study.py`, `dequantize_study.py`) read it."""

    surface: str
    scheme: str
    truth: np.ndarray
    disc: hr.Discretization
    codes: np.ndarray

    def error(self, height) -> float:
        """RMSE modulo the null space, over the truth's range."""
        return float(hr.rmse_modulo_null_space(height, self.truth, self.disc)) / float(np.ptp(self.truth))

    def share(self, height) -> float:
        """The share of pixels whose codes the map of `height` gives back."""
        return float(jnp.mean(reencodes(jnp.asarray(height), jnp.asarray(self.codes), self.disc, 8, "truncate")))

    def baseline(self) -> tuple[dict, np.ndarray]:
        """The row's first fields (least squares' error, and `Consistent`'s over it with its share)
        and `Consistent`'s height."""
        least_squares = np.asarray(hr.reconstruct(self.codes, self.disc).height)
        consistent = np.asarray(hr.reconstruct(self.codes, self.disc, "consistent").height)
        base = self.error(least_squares)
        row = {"surface": self.surface, "rule": f"{self.scheme}/wrap", "size": self.truth.shape[0], "ls_rmse": base}
        row["consistent"] = self.error(consistent) / base
        row["consistent_reencoded"] = self.share(consistent)
        return row, consistent


def study_maps(size: int, names, schemes):
    """The `StudyMap` of each surface in `names` (analytic, ``size``²) under each scheme."""
    for name in names:
        truth = np.asarray(SURFACES[name][1](size), np.float64)
        for scheme in schemes:
            disc = hr.Discretization(scheme, "wrap", 4.0, left_handed=True, y_axis="up")
            codes = np.asarray(hr.encode(hr.normals_from_height(jnp.asarray(truth), disc), bits=8))
            yield StudyMap(name, scheme, truth, disc, codes)
