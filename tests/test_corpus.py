"""A corpus of bad and unusual inputs to the command line, each with its expected outcome.

Every case builds its files in a fresh folder and runs `heightrecon.cli.main` in this process
(a subprocess per case would import JAX each time). The outcome is one of

- a clear error: exit 2 and exactly one line ``heightrecon: error: ...`` on stderr that names the
  file (or the option) and says what to do; no traceback, no NumPy or JAX warning, and the
  command line's own words (``--overwrite``, not ``overwrite=True``);
- a correct result: exit 0 (1 for a batch with failures), only the warnings the case expects,
  and, where the case has a truth, heights that correlate with it.

The maps share one shape, one discretization and one background mask, so that the solvers compile
a handful of times for the whole corpus.
"""

from __future__ import annotations

import dataclasses
import os
import re
from pathlib import Path

import numpy as np
import pytest

import heightrecon as hr
from heightrecon import io
from heightrecon.cli import main
from heightrecon.conventions import as_convention
from heightrecon.data import bricks_paths
from heightrecon.surfaces import gaussian_bumps

SHAPE = (24, 24)
OPENGL = as_convention("opengl")
DISC = OPENGL.discretization("centred", "wrap", 4.0)
TRUTH = np.asarray(gaussian_bumps(SHAPE, seed=3), np.float64)
NORMALS = np.asarray(hr.normals_from_height(TRUTH, DISC), np.float64)
CODES = np.asarray(hr.encode(NORMALS, bits=8))
#: The object of photometric-stereo style maps: a disc covering a third of the map; the background
#: around it is the majority, so that it decides every reading of the map unless it is masked.
_ROWS, _COLUMNS = np.indices(SHAPE)
OBJECT = (_ROWS - 11.5) ** 2 + (_COLUMNS - 11.5) ** 2 < 8**2
SCALE = ("--scale", "4")

#: Text that only leaks from NumPy, JAX or Python internals.
_LEAKS = (
    "Traceback",
    "RuntimeWarning",
    "encountered in",
    "DeprecationWarning",
    "jax.",
    "jaxlib",
    "XlaRuntimeError",
    "Errno 30",
)
#: A temporary file's name as `tempfile.mkstemp` makes it (``.h-k3j_x9ab.png``).
_TEMPORARY = re.compile(r"/\.[^/\s]+-[a-z0-9_]{8}(\.|\b)")


@dataclasses.dataclass
class Error:
    """Exit 2 with one error line that contains `names` (the file or option) and each of `says`."""

    argv: list
    names: str
    says: tuple[str, ...] = ()
    before_reading: bool = False  # nothing printed on stdout: found before any work
    kept: dict = dataclasses.field(default_factory=dict)  # files that must be left as they were


@dataclasses.dataclass
class Result:
    """Exit `code`; `warns` are the warnings expected (one line each); `output` holds heights
    correlating with `truth` on `where` (default: every finite pixel)."""

    argv: list
    code: int = 0
    warns: tuple[str, ...] = ()
    says: tuple[str, ...] = ()  # on stdout
    output: Path | None = None
    truth: np.ndarray | None = None
    where: np.ndarray | None = None


CASES = {}


def case(function):
    CASES[function.__name__] = function
    return function


def _png(path: Path, pixels) -> str:
    io.write_image(path, np.asarray(pixels))
    return str(path)


def _background(value: int) -> np.ndarray:
    codes = CODES.copy()
    codes[~OBJECT] = value
    return codes


def _mask_file(path: Path, inside=OBJECT) -> str:
    return _png(path, np.where(inside, 255, 0).astype(np.uint8))


def _height(source, out: Path, *more) -> list:
    return ["height", str(source), "-o", str(out), *SCALE, *more]


def _result(tmp: Path, source, *more, suffix=".npy", where=None, warns=()) -> Result:
    out = tmp / f"h{suffix}"
    return Result(_height(source, out, *more), output=out, truth=TRUTH, where=where, warns=warns)


# --------------------------------------------------------------------------------------------
# Files that are not images


@case
def missing_file(tmp):
    return Error(_height(tmp / "nope.png", tmp / "h.png"), "nope.png", ("no such file",), True)


@case
def folder_instead_of_file(tmp):
    (tmp / "d.png").mkdir()
    return Error(_height(tmp / "d.png", tmp / "h.png"), "d.png", ("not a file",), True)


@case
def empty_file(tmp):
    (tmp / "e.png").write_bytes(b"")
    return Error(_height(tmp / "e.png", tmp / "h.png"), "e.png", ("the file is empty",), True)


@case
def truncated_png(tmp):
    data = Path(_png(tmp / "n.png", CODES)).read_bytes()
    (tmp / "cut.png").write_bytes(data[: len(data) // 2])
    return Error(_height(tmp / "cut.png", tmp / "h.png"), "cut.png", ("end of file",))


@case
def text_file_named_png(tmp):
    (tmp / "t.png").write_text("not an image\n")
    return Error(_height(tmp / "t.png", tmp / "h.png"), "t.png", ("cannot read as an image",))


@case
def unsupported_extension(tmp):
    (tmp / "n.jpg").write_bytes(b"\xff\xd8\xff")
    return Error(_height(tmp / "n.jpg", tmp / "h.png"), "n.jpg", ("unsupported file type '.jpg'", ".png, .tif"), True)


@case
def no_extension(tmp):
    (tmp / "map").write_bytes(b"x")
    return Error(_height(tmp / "map", tmp / "h.png"), "map", ("unsupported file type",), True)


@case
def corrupt_exr(tmp):
    (tmp / "bad.exr").write_bytes(bytes(range(256)) * 3)
    return Error(_height(tmp / "bad.exr", tmp / "h.png"), "bad.exr", ("cannot read as an image",))


@case
def corrupt_npy(tmp):
    (tmp / "a.npy").write_bytes(b"\x93NUMPY garbage")
    return Error(_height(tmp / "a.npy", tmp / "h.png"), "a.npy", ("not a readable .npy array",))


@case
def npy_of_four_dimensions(tmp):
    np.save(tmp / "a.npy", np.zeros((2, 4, 4, 3)))
    return Error(_height(tmp / "a.npy", tmp / "h.png"), "a.npy", ("expected an array of shape",))


@case
def npy_of_booleans(tmp):
    np.save(tmp / "a.npy", np.ones((8, 8, 3), bool))
    return Error(_height(tmp / "a.npy", tmp / "h.png"), "a.npy", ("expected a numeric array",))


# --------------------------------------------------------------------------------------------
# Sizes


#: A strip one pixel high: a periodic profile, so that every strip rule holds on it exactly.
STRIP = 0.5 * np.sin(2 * np.pi * np.arange(96) / 96)[None, :] + 0.2 * np.cos(6 * np.pi * np.arange(96) / 96)[None, :]


def _strip_map(path: Path, disc, strip=STRIP) -> str:
    return _png(path, np.asarray(hr.encode(hr.normals_from_height(strip, disc), bits=8)))


@case
def one_pixel(tmp):
    return Error(
        _height(_png(tmp / "one.png", CODES[:1, :1]), tmp / "h.png"),
        "one.png",
        ("1 x 1 pixels", "a single sample", "use a map of at least 2 x 2 pixels"),
    )


@case
def one_row_strip(tmp):
    """The default rule (centred, wrap-around) holds on a strip: nothing differs across it."""
    source = _strip_map(tmp / "s.png", DISC)
    argv = _height(source, tmp / "h.npy", "--convention", "opengl")
    return Result(argv, output=tmp / "h.npy", truth=STRIP)


@case
def one_row_strip_one_sided_free(tmp):
    disc = OPENGL.discretization("one-sided", "free", 4.0)
    source = _strip_map(tmp / "s.png", disc, STRIP[:, :80])  # not periodic: free ends
    argv = _height(source, tmp / "h.npy", "--scheme", "one-sided", "--boundary", "free", "--convention", "opengl")
    return Result(argv, output=tmp / "h.npy", truth=STRIP[:, :80])


@case
def one_column_strip_one_sided_free(tmp):
    disc = OPENGL.discretization("one-sided", "free", 4.0)
    source = _strip_map(tmp / "s.png", disc, STRIP.T[:80])
    argv = _height(source, tmp / "h.npy", "--scheme", "one-sided", "--boundary", "free")
    # Only y slopes: which way y points cannot be measured, and the command says so.
    return Result(
        argv, output=tmp / "h.npy", truth=STRIP.T[:80], warns=("the convention cannot be told from this map",)
    )


@case
def one_column_strip_duplicate(tmp):
    argv = _height(_png(tmp / "s.png", CODES[:, :1]), tmp / "h.png", "--boundary", "duplicate")
    return Error(argv, "s.png", ("1 x 24 pixels", "1 pixel wide", "pass --boundary free"))


@case
def two_row_strip_centred(tmp):
    return Error(
        _height(_png(tmp / "s.png", CODES[:2]), tmp / "h.png"),
        "s.png",
        ("24 x 2 pixels", "centred differences need at least 3", "--scheme one-sided"),
    )


@case
def two_by_two_centred(tmp):
    return Error(
        _height(_png(tmp / "t.png", CODES[:2, :2]), tmp / "h.png"),
        "t.png",
        ("centred differences need at least 3", "pass --scheme one-sided"),
    )


@case
def two_by_two_one_sided(tmp):
    n = np.asarray(hr.normals_from_height(TRUTH[:2, :2], OPENGL.discretization("one-sided", "wrap", 4.0)))
    path = _png(tmp / "t.png", hr.encode(n))
    return Result(_height(path, tmp / "h.npy", "--scheme", "one-sided", "--convention", "opengl"))


# --------------------------------------------------------------------------------------------
# Images that are not normal maps


@case
def all_black(tmp):
    return Error(
        _height(_png(tmp / "k.png", np.zeros((*SHAPE, 3), np.uint8)), tmp / "h.png"),
        "k.png",
        ("do not decode to unit normals", "--layout"),
    )


@case
def all_white(tmp):
    return Error(
        _height(_png(tmp / "w.png", np.full((*SHAPE, 3), 255, np.uint8)), tmp / "h.png"),
        "w.png",
        ("do not decode to unit normals", "--layout"),
    )


@case
def constant_grey_128(tmp):
    return Error(
        _height(_png(tmp / "g.png", np.full((*SHAPE, 3), 128, np.uint8)), tmp / "h.png"),
        "g.png",
        ("do not decode to unit normals",),
    )


@case
def grey_gradient(tmp):
    grey = np.repeat(np.linspace(0, 255, SHAPE[1]).astype(np.uint8)[None, :, None], SHAPE[0], 0)
    return Error(
        _height(_png(tmp / "g.png", np.repeat(grey, 3, 2)), tmp / "h.png"), "g.png", ("do not decode to unit normals",)
    )


@case
def negative_z(tmp):
    # Unit vectors whose z is below 0 everywhere, with no record: the map of a convention that
    # stores z negated (x+y+z-), read so, and the height is the map's (it was refused before).
    codes = CODES.copy()
    codes[..., 2] = 255 - codes[..., 2]
    found = _result(tmp, _png(tmp / "z.png", codes))
    return dataclasses.replace(found, says=("z is stored negated", "convention x+y+z- (detected"))


@case
def height_image_given_as_normal_map(tmp):
    io.write_height(tmp / "h16.png", TRUTH)
    return Error(
        _height(tmp / "h16.png", tmp / "h.png"), "h16.png", ("one channel is a height image", "heightrecon normals")
    )


@case
def colour_texture(tmp):
    return Error(_height(bricks_paths()[0], tmp / "h.png"), "Bricks.png", ("do not decode to unit normals",))


@case
def five_channels(tmp):
    np.save(tmp / "five.npy", np.zeros((*SHAPE, 5), np.float32))
    return Error(_height(tmp / "five.npy", tmp / "h.png"), "five.npy", ("2 to 4 channels",))


@case
def huge_float_values(tmp):
    np.save(tmp / "big.npy", np.full((*SHAPE, 3), 1e200))
    return Error(_height(tmp / "big.npy", tmp / "h.png"), "big.npy", ("do not decode to unit normals", "--range"))


@case
def signed_exr_read_as_unit(tmp):
    io.write_image(tmp / "s.exr", NORMALS.astype(np.float32))
    return Error(
        _height(tmp / "s.exr", tmp / "h.png", "--range", "unit"),
        "s.exr",
        ("do not decode to unit normals", "--layout and --range"),
    )


@case
def every_pixel_not_finite(tmp):
    io.write_image(tmp / "nan.exr", np.full((*SHAPE, 3), np.nan, np.float32))
    return Error(_height(tmp / "nan.exr", tmp / "h.png"), "nan.exr", ("no pixel is finite",))


# --------------------------------------------------------------------------------------------
# Maps that are fine, in every encoding


@case
def eight_bit_png(tmp):
    return _result(tmp, _png(tmp / "n.png", CODES), suffix=".png")


@case
def sixteen_bit_png(tmp):
    return _result(tmp, _png(tmp / "n.png", hr.encode(NORMALS, bits=16)), suffix=".exr")


@case
def flat_map(tmp):
    flat = np.zeros((*SHAPE, 3), np.uint8) + np.array([128, 128, 255], np.uint8)
    out = tmp / "h.npy"
    return Result(_height(_png(tmp / "f.png", flat), out), warns=("cannot be told",), says=("confidence 0",))


@case
def nan_pixels_in_exr(tmp):
    colour = ((NORMALS + 1) / 2).astype(np.float32)
    colour[~OBJECT] = np.nan
    io.write_image(tmp / "n.exr", colour)
    return _result(tmp, tmp / "n.exr", where=OBJECT)


@case
def infinite_pixels_in_exr(tmp):
    colour = ((NORMALS + 1) / 2).astype(np.float32)
    colour[~OBJECT, 0] = np.inf
    io.write_image(tmp / "n.exr", colour)
    return _result(tmp, tmp / "n.exr", where=OBJECT)


@case
def half_float_exr(tmp):
    io.write_image(tmp / "n.exr", ((NORMALS + 1) / 2).astype(np.float16))
    return _result(tmp, tmp / "n.exr")


@case
def float_tiff_unit(tmp):
    io.write_image(tmp / "n.tif", ((NORMALS + 1) / 2).astype(np.float32))
    return _result(tmp, tmp / "n.tif")


@case
def float_tiff_signed(tmp):
    io.write_image(tmp / "n.tif", NORMALS.astype(np.float32))
    return _result(tmp, tmp / "n.tif", suffix=".tif")


@case
def two_channel_rg(tmp):
    return _result(tmp, _png(tmp / "rg.png", CODES[..., :2]), "--convention", "opengl")


@case
def dxt5nm_ag(tmp):
    x, y = CODES[..., 0], CODES[..., 1]
    ag = np.stack([np.full_like(x, 255), y, np.zeros_like(x), x], -1)
    return _result(tmp, _png(tmp / "ag.png", ag), "--convention", "opengl")


@case
def srgb_looking_map(tmp):
    c = CODES / 255
    srgb = np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055)
    path = _png(tmp / "s.png", np.round(srgb * 255).astype(np.uint8))
    return Result(_height(path, tmp / "h.npy"), warns=("looks saved as sRGB by mistake",))


@case
def unicode_file_name(tmp):
    return _result(tmp, _png(tmp / "карта-法線.png", CODES))


@case
def spaces_in_names(tmp):
    (tmp / "my maps").mkdir()
    out = tmp / "my maps" / "the height.npy"
    path = _png(tmp / "my maps" / "normal map.png", CODES)
    return Result(_height(path, out), output=out, truth=TRUTH)


@case
def telescoping_on_a_clean_float_map(tmp):
    np.save(tmp / "n.npy", NORMALS)
    return _result(tmp, tmp / "n.npy", "--method", "telescoping", "--convention", "opengl")


# --------------------------------------------------------------------------------------------
# Backgrounds and masks (issue #14, item 2)


@case
def white_background_with_mask_file(tmp):
    return _result(tmp, _png(tmp / "n.png", _background(255)), "--mask", _mask_file(tmp / "m.png"), where=OBJECT)


@case
def black_background_with_mask_file(tmp):
    return _result(tmp, _png(tmp / "n.png", _background(0)), "--mask", _mask_file(tmp / "m.png"), where=OBJECT)


@case
def white_background_rgba_alpha_mask(tmp):
    alpha = np.where(OBJECT, 255, 0).astype(np.uint8)[..., None]
    path = _png(tmp / "n.png", np.concatenate([_background(255), alpha], -1))
    return _result(tmp, path, "--mask", "alpha", where=OBJECT)


@case
def white_background_without_mask(tmp):
    return Error(
        _height(_png(tmp / "n.png", _background(255)), tmp / "h.png"),
        "n.png",
        ("do not decode to unit normals", "pass --mask FILE"),
    )


@case
def white_background_rgba_without_mask(tmp):
    alpha = np.where(OBJECT, 255, 0).astype(np.uint8)[..., None]
    path = _png(tmp / "n.png", np.concatenate([_background(255), alpha], -1))
    return Error(_height(path, tmp / "h.png"), "n.png", ("pass --mask alpha or --mask FILE",))


@case
def info_with_alpha_as_the_mask(tmp):
    alpha = np.where(OBJECT, 255, 0).astype(np.uint8)[..., None]
    path = _png(tmp / "n.png", np.concatenate([_background(0), alpha], -1))
    return Result(["info", path, "--mask", "alpha"], says=("kind: normal map", "alpha as mask", "opengl (x+y+z+)"))


@case
def non_binary_mask(tmp):
    grades = np.where(OBJECT, np.arange(1, SHAPE[1] + 1, dtype=np.uint8)[None, :] * 10, 0)
    path = _png(tmp / "m.png", grades.astype(np.uint8))
    return _result(tmp, _png(tmp / "n.png", _background(255)), "--mask", path, where=OBJECT)


@case
def rgba_alpha_all_zero_as_mask(tmp):
    rgba = np.concatenate([CODES, np.zeros((*SHAPE, 1), np.uint8)], -1)
    return Error(
        _height(_png(tmp / "n.png", rgba), tmp / "h.png", "--mask", "alpha"),
        "n.png",
        ("every pixel is transparent", "--mask none"),
    )


@case
def rgba_alpha_all_zero_ignored(tmp):
    rgba = np.concatenate([CODES, np.zeros((*SHAPE, 1), np.uint8)], -1)
    return _result(tmp, _png(tmp / "n.png", rgba))


@case
def alpha_mask_on_an_rgb_map(tmp):
    return Error(
        _height(_png(tmp / "n.png", CODES), tmp / "h.png", "--mask", "alpha"),
        "n.png",
        ("needs a fourth channel", "--mask none"),
    )


@case
def mask_of_the_wrong_size(tmp):
    mask = _png(tmp / "m.png", np.full((4, 5), 255, np.uint8))
    return Error(
        _height(_png(tmp / "n.png", CODES), tmp / "h.png", "--mask", mask),
        "m.png",
        ("the mask is 5 x 4 but the map is 24 x 24", "mask of the map's size"),
    )


@case
def mask_that_selects_nothing(tmp):
    mask = _mask_file(tmp / "m.png", np.zeros(SHAPE, bool))
    return Error(_height(_png(tmp / "n.png", CODES), tmp / "h.png", "--mask", mask), "m.png", ("selects no pixel",))


@case
def mask_file_missing(tmp):
    return Error(
        _height(_png(tmp / "n.png", CODES), tmp / "h.png", "--mask", tmp / "nomask.png"),
        "nomask.png",
        ("no such file",),
    )


@case
def mask_file_not_an_image(tmp):
    (tmp / "m.png").write_text("zeros and ones")
    return Error(
        _height(_png(tmp / "n.png", CODES), tmp / "h.png", "--mask", tmp / "m.png"),
        "m.png",
        ("cannot read as an image",),
    )


@case
def telescoping_with_a_mask(tmp):
    argv = _height(
        _png(tmp / "n.png", _background(255)),
        tmp / "h.png",
        "--mask",
        _mask_file(tmp / "m.png"),
        "--method",
        "telescoping",
    )
    return Error(argv, "n.png", ("takes no mask", "--method cg"))


# --------------------------------------------------------------------------------------------
# Outputs (items 3, 8, 9)


@case
def output_exists(tmp):
    kept = {tmp / "h.png": b"someone's heights"}
    (tmp / "h.png").write_bytes(kept[tmp / "h.png"])
    return Error(
        _height(_png(tmp / "n.png", CODES), tmp / "h.png"), "h.png", ("file exists", "pass --overwrite"), True, kept
    )


@case
def output_is_the_input(tmp):
    path = _png(tmp / "n.png", CODES)
    return Error(
        _height(path, path, "--overwrite"),
        "n.png",
        ("would replace the input",),
        True,
        {Path(path): Path(path).read_bytes()},
    )


@case
def output_is_the_input_spelled_otherwise(tmp):
    path = _png(tmp / "n.png", CODES)
    (tmp / "sub").mkdir()
    other = tmp / "sub" / ".." / "." / "n.png"
    return Error(
        _height(path, other, "--overwrite"),
        "n.png",
        ("would replace the input",),
        True,
        {Path(path): Path(path).read_bytes()},
    )


@case
def output_is_a_hard_link_to_the_input(tmp):
    path = _png(tmp / "n.png", CODES)
    os.link(path, tmp / "link.png")
    return Error(
        _height(path, tmp / "link.png", "--overwrite"),
        "link.png",
        ("would replace the input",),
        True,
        {Path(path): Path(path).read_bytes()},
    )


@case
def output_is_the_mask(tmp):
    mask = _mask_file(tmp / "m.png")
    argv = _height(_png(tmp / "n.png", _background(255)), mask, "--mask", mask, "--overwrite")
    return Error(argv, "m.png", ("would replace the input",), True, {Path(mask): Path(mask).read_bytes()})


@case
def output_folder_missing(tmp):
    return Error(
        _height(_png(tmp / "n.png", CODES), tmp / "nowhere" / "h.png"),
        "nowhere",
        ("does not exist", "create it first"),
        True,
    )


@case
def output_folder_is_a_file(tmp):
    (tmp / "notes.txt").write_text("a file, not a folder")
    return Error(
        _height(_png(tmp / "n.png", CODES), tmp / "notes.txt" / "h.png"),
        "notes.txt",
        ("is a file, not a folder",),
        True,
    )


@case
def output_is_a_folder(tmp):
    (tmp / "h.png").mkdir()
    return Error(_height(_png(tmp / "n.png", CODES), tmp / "h.png"), "h.png", ("is a folder, not a file name",), True)


@case
def output_of_unsupported_type(tmp):
    return Error(_height(_png(tmp / "n.png", CODES), tmp / "h.jpg"), "h.jpg", ("unsupported file type '.jpg'",), True)


# --------------------------------------------------------------------------------------------
# Options


def _option_case(flag, value, says):
    def build(tmp):
        argv = ["height", _png(tmp / "n.png", CODES), "-o", str(tmp / "h.png"), flag, value]
        return Error(argv, flag, says, True)

    return build


for _name, _flag, _value, _says in [
    ("scale_zero", "--scale", "0", ("expected a positive number", "got '0'", "--help")),
    ("scale_negative", "--scale", "-1", ("expected a positive number",)),
    ("scale_nan", "--scale", "nan", ("expected a positive number",)),
    ("scale_three_values", "--scale", "a,b,c", ("pair 'SX,SY'",)),
    ("scale_infinite", "--scale", "4,inf", ("expected a positive number",)),
    ("convention_too_short", "--convention", "x+y+", ("Unknown convention 'x+y+'", "opengl")),
    ("convention_repeats_an_axis", "--convention", "x+x+z+", ("must name each of x, y and z once",)),
    ("unknown_method", "--method", "poisson", ("invalid choice: 'poisson'",)),
    ("bits_twelve", "--bits", "12", ("invalid choice: 12",)),
    ("bits_not_a_number", "--bits", "many", ("invalid int value",)),
    ("rounding_typo", "--rounding", "rund", ("invalid choice: 'rund'", "truncate")),
    ("layout_typo", "--layout", "bgr", ("invalid choice: 'bgr'",)),
]:
    CASES[_name] = _option_case(_flag, _value, _says)


@case
def output_option_missing(tmp):
    return Error(["height", _png(tmp / "n.png", CODES)], "-o/--output", ("required",), True)


@case
def fft_on_a_free_boundary(tmp):
    argv = _height(
        _png(tmp / "n.png", CODES),
        tmp / "h.png",
        "--method",
        "fft",
        "--scheme",
        "one-sided",
        "--boundary",
        "free",
        "--convention",
        "opengl",
    )
    return Error(argv, "n.png", ("needs a wrap-around boundary", "--method dct"))


@case
def dct_on_wrap_around(tmp):
    argv = _height(_png(tmp / "n.png", CODES), tmp / "h.png", "--method", "dct")
    return Error(argv, "n.png", ("one-sided differences on a free boundary", "--method fft"))


@case
def layout_ag_on_three_channels(tmp):
    argv = _height(_png(tmp / "n.png", CODES), tmp / "h.png", "--layout", "ag")
    return Error(argv, "n.png", ("layout 'ag' needs four channels",))


@case
def layout_rgb_on_two_channels(tmp):
    argv = _height(_png(tmp / "n.png", CODES[..., :2]), tmp / "h.png", "--layout", "rgb")
    return Error(argv, "n.png", ("layout 'rgb' needs three channels",))


@case
def damaged_scheme_metadata(tmp):
    io.write_image(tmp / "n.png", CODES, attributes={io.SCHEME_KEY: "sideways"})
    return Error(
        ["height", str(tmp / "n.png"), "-o", str(tmp / "h.png")],
        "n.png",
        ("metadata 'sideways' is damaged", "pass --scheme"),
    )


@case
def damaged_convention_metadata(tmp):
    io.write_image(tmp / "n.png", CODES, attributes={io.CONVENTION_KEY: "sideways"})
    return Error(
        ["height", str(tmp / "n.png"), "-o", str(tmp / "h.png")],
        "n.png",
        ("metadata 'sideways' is damaged", "pass --convention"),
    )


# --------------------------------------------------------------------------------------------
# info, normals, batch and demo


@case
def info_on_one_pixel(tmp):
    return Result(
        ["info", _png(tmp / "one.png", CODES[:1, :1])],
        says=("size: 1 x 1", "needs a map of at least 3 x 3 pixels", "invalid pixels: 0 of 1"),
    )


@case
def info_on_infinite_pixels(tmp):
    colour = ((NORMALS + 1) / 2).astype(np.float32)
    colour[0, :3, 0] = np.inf
    io.write_image(tmp / "n.exr", colour)
    return Result(["info", str(tmp / "n.exr")], says=("kind: normal map", "invalid pixels: 3 of 576"))


@case
def info_on_a_height_exr_with_nan_and_inf(tmp):
    heights = TRUTH.astype(np.float32)
    heights[0, 0], heights[1, 1] = np.nan, np.inf
    io.write_image(tmp / "h.exr", heights)
    return Result(["info", str(tmp / "h.exr")], says=("kind: height image", "1 unknown (NaN), 1 infinite"))


@case
def info_with_a_mask_on_a_white_background(tmp):
    path = _png(tmp / "n.png", _background(255))
    return Result(
        ["info", path, "--mask", _mask_file(tmp / "m.png")],
        says=("kind: normal map", "opengl", f"invalid pixels: {np.count_nonzero(~OBJECT)} of 576"),
    )


@case
def info_without_a_mask_on_a_white_background(tmp):
    return Result(["info", _png(tmp / "n.png", _background(255))], says=("kind: not a normal map", "pass --mask"))


@case
def info_on_a_missing_file(tmp):
    return Error(["info", str(tmp / "nope.exr")], "nope.exr", ("no such file",), True)


@case
def normals_output_is_the_input(tmp):
    io.write_height(tmp / "h.png", TRUTH)
    argv = ["normals", str(tmp / "h.png"), "-o", str(tmp / "h.png"), "--overwrite"]
    return Error(argv, "h.png", ("would replace the input",), True, {tmp / "h.png": (tmp / "h.png").read_bytes()})


@case
def normals_of_a_one_row_height_image(tmp):
    io.write_height(tmp / "h.png", TRUTH[:1])
    return Error(
        ["normals", str(tmp / "h.png"), "-o", str(tmp / "n.png"), "--boundary", "extrapolate"],
        "h.png",
        ("the height image is 24 x 1 pixels", "1 pixel high", "pass --boundary free"),
    )


@case
def normals_of_heights_with_nan(tmp):
    heights = TRUTH.copy()
    heights[3, 3] = np.nan
    np.save(tmp / "h.npy", heights)
    return Error(
        ["normals", str(tmp / "h.npy"), "-o", str(tmp / "n.png")],
        "h.npy",
        ("1 height value(s) are unknown (NaN)", "fill them first"),
    )


@case
def batch_on_an_empty_folder(tmp):
    (tmp / "maps").mkdir()
    return Error(["batch", str(tmp / "maps"), "-o", str(tmp / "out")], "maps", ("no normal maps",), True)


@case
def batch_on_a_file(tmp):
    path = _png(tmp / "n.png", CODES)
    return Error(["batch", path, "-o", str(tmp / "out")], "n.png", ("not a folder",), True)


@case
def batch_into_a_file(tmp):
    (tmp / "maps").mkdir()
    _png(tmp / "maps" / "a.png", CODES)
    (tmp / "out").write_text("a file")
    return Error(["batch", str(tmp / "maps"), "-o", str(tmp / "out")], "out", ("is a file, not a folder",), True)


@case
def batch_with_one_bad_map(tmp):
    maps = tmp / "maps"
    maps.mkdir()
    _png(maps / "a.png", CODES)
    (maps / "b.png").write_text("not an image")
    _png(maps / "c.png", np.full((*SHAPE, 3), 255, np.uint8))
    argv = ["batch", str(maps), "-o", str(tmp / "out"), *SCALE]
    return Result(
        argv,
        code=1,
        says=("batch: 1 of 3 map(s) written", "2 failed: b.png, c.png"),
        output=tmp / "out" / "a_height.png",
        truth=TRUTH,
    )


@case
def batch_would_replace_one_of_its_maps(tmp):
    _png(tmp / "a.png", CODES)
    _png(tmp / "a_height.png", CODES)
    argv = ["batch", str(tmp), "-o", str(tmp), *SCALE, "--overwrite"]
    return Result(argv, code=1, says=("1 failed: a.png",), output=tmp / "a_height_height.png", truth=TRUTH)


@case
def demo_size_zero(tmp):
    return Error(["demo", "--size", "0", "--out", str(tmp / "d")], "--size", ("at least 3",), True)


@case
def demo_into_a_file(tmp):
    (tmp / "d").write_text("a file")
    return Error(
        ["demo", "--size", "8", "--out", str(tmp / "d")], "d", ("is a file, not a folder", "choose another --out"), True
    )


# --------------------------------------------------------------------------------------------
# Running the corpus


def _assert_cli_words(text: str) -> None:
    for python in ("=True", "=False", "='", "rounding=", "value_range=", "alpha="):
        assert python not in text, text
    for leak in _LEAKS:
        assert leak not in text, text
    assert not _TEMPORARY.search(text), text


def _correlation(heights: np.ndarray, truth: np.ndarray, where) -> float:
    known = np.isfinite(heights) if where is None else where
    assert np.isfinite(heights[known]).all()
    return float(np.corrcoef(heights[known], truth[known])[0, 1])


def _check_error(expected: Error, code, out, err):
    lines = err.strip().splitlines()
    assert code == 2, (code, out, err)
    assert len(lines) == 1, err
    line = lines[0]
    assert line.startswith("heightrecon: error: "), line
    assert expected.names in line, line
    for text in expected.says:
        assert text in line, line
    _assert_cli_words(line)
    if expected.before_reading:
        assert out == "", out
    for path, data in expected.kept.items():
        assert path.read_bytes() == data, path


def _check_result(expected: Result, code, out, err):
    assert code == expected.code, (code, out, err)
    for line in err.strip().splitlines():
        if line.startswith("["):  # batch progress
            continue
        if line.startswith("heightrecon: error: ") and expected.code == 1:
            _assert_cli_words(line)
            continue
        assert line.startswith("heightrecon: warning: "), err
        assert any(text in line for text in expected.warns), err
        _assert_cli_words(line)
    for text in expected.warns:
        assert text in err, err
    for text in expected.says:
        assert text in out, out
    _assert_cli_words(out)
    if expected.output is not None:
        heights = io.read_height(expected.output).height
        assert heights.shape == (SHAPE if expected.truth is None else expected.truth.shape)
        if expected.truth is not None:
            assert _correlation(heights, expected.truth, expected.where) > 0.99


def test_the_corpus_is_large_enough():
    assert len(CASES) >= 60


@pytest.mark.parametrize("name", sorted(CASES))
def test_corpus(name, tmp_path, capfd):
    expected = CASES[name](tmp_path)
    capfd.readouterr()
    code = main([str(a) for a in expected.argv])
    out, err = capfd.readouterr()
    if isinstance(expected, Error):
        _check_error(expected, code, out, err)
    else:
        _check_result(expected, code, out, err)
    leftovers = [p.name for p in tmp_path.rglob(".*")]
    assert not leftovers, leftovers  # no temporary or probe file left behind
