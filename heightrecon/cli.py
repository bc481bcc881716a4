"""The `heightrecon` command line: normals, height, info, batch and demo.

Every user error ends with one line ``heightrecon: error: ...`` on stderr, naming the file and the
fix in the command line's own words (its flags, not the library's keywords), and exit status 2
(``--debug`` shows the traceback); `batch` exits with 1 if some files failed. Outputs are checked
before any work (folder, existing file, output equal to an input) and never replace a file
without ``--overwrite``. A closed stdout (``heightrecon info map.png | head -2``) ends the run
quietly with status 141, as a shell reports a program stopped by SIGPIPE.

This module is the arguments and the printing only: what a map's pixels mean and every setting
it is read with (given here, recorded in the file, detected or the default) are decided by
`heightrecon._normal_map`, files are read and written by `heightrecon.io`.

JAX is imported only by the commands that compute, so ``--help`` and errors about files answer at
once.
"""

from __future__ import annotations

import argparse
import collections
import concurrent.futures
import contextlib
import os
import queue
import re
import sys
import threading
import time
import traceback
import warnings
from pathlib import Path
from typing import NamedTuple, get_args

import numpy as np

from . import _normal_map, io
from ._discretization import Boundary, Rounding, Scheme

EXIT_USER_ERROR = 2
EXIT_SOME_FAILED = 1
EXIT_INTERNAL_ERROR = 70  # sysexits' EX_SOFTWARE: a bug, not the user's input
EXIT_BROKEN_PIPE = 141  # 128 + SIGPIPE

#: --prior: the sign of x that `detect_convention` assumes (its `x_sign`).
_PRIORS = {"x+": 1, "x-": -1}


def _later_choice(load, *first):
    """An argparse type for a vocabulary that a module importing JAX defines: `first`, then the
    values `load()` returns. They are read only to check a value other than `first`, so that
    building the parser and ``--help`` import no JAX (argparse's `choices` would read them for
    every help text); options of this type give a metavar instead."""

    def check(text: str) -> str:
        if text in first:
            return text
        allowed = (*first, *load())
        if text not in allowed:
            raise argparse.ArgumentTypeError(f"invalid choice: {text!r} (choose from {', '.join(map(repr, allowed))})")
        return text

    return check


def _methods() -> tuple[str, ...]:
    from ._reconstruct import METHODS

    return tuple(METHODS)


_METHOD = _later_choice(_methods, "auto")


def _echo(*parts) -> None:
    print(*parts, flush=True)


# --------------------------------------------------------------------------------------------
# The library's words and the command line's


#: The keyword arguments that library messages name, and the flag that says the same here.
_FLAG_OF_KEYWORD = {
    "alpha": "--mask",
    "boundary": "--boundary",
    "convention": "--convention",
    "layout": "--layout",
    "mask": "--mask",
    "method": "--method",
    "overwrite": "--overwrite",
    "rounding": "--rounding",
    "scale": "--scale",
    "scheme": "--scheme",
    "value_range": "--range",
}
#: Keyword values that the flag spells differently; an empty spelling is the bare flag.
_FLAG_VALUE = {("alpha", "mask"): "alpha", ("alpha", "ignore"): "none", ("overwrite", "True"): ""}
#: ``keyword=value``, not inside a file name, nor a Python expression (``mask=normals[..., 2]``).
_KEYWORD = re.compile(
    r"(?<![\w/.-])(" + "|".join(_FLAG_OF_KEYWORD) + r")=('[^']*'|\"[^\"]*\"|[\w+-]+(?:\.\d+)?)?(?![\w\[(])"
)


def _in_flags(message: str) -> str:
    """`message` with the library's ``keyword=value`` spellings replaced by flags:
    ``rounding='round'`` → ``--rounding round``, ``overwrite=True`` → ``--overwrite``,
    ``alpha='mask'`` → ``--mask alpha``, ``value_range=`` → ``--range``."""

    def flag(match: re.Match) -> str:
        keyword, value = match.group(1), (match.group(2) or "").strip("'\"")
        value = _FLAG_VALUE.get((keyword, value), value)
        return f"{_FLAG_OF_KEYWORD[keyword]} {value}".rstrip()

    return _KEYWORD.sub(flag, message)


class _UsageError(Exception):
    """A bad command line, reported like every other error."""


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one ``heightrecon: error:`` line, not a usage block."""

    def error(self, message):
        raise _UsageError(f"{message.rstrip('.')}; see '{self.prog} --help'.")


# --------------------------------------------------------------------------------------------
# Arguments


def _scale_arg(text: str) -> tuple[float, float]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) == 1:
        values *= 2
    if len(values) != 2 or not all(np.isfinite(v) and v > 0 for v in values):
        raise argparse.ArgumentTypeError(
            f"expected a positive number or a pair 'SX,SY', such as 4 or 4,2; got {text!r}"
        )
    return values[0], values[1]


def _convention_arg(text: str):
    from .conventions import as_convention

    try:
        return as_convention(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def _convention_or_auto(text: str):
    return "auto" if text.strip().lower() == "auto" else _convention_arg(text)


def _whole_number(what: str, least: int):
    """An argparse type: a whole number of `what`, at least `least`."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = least - 1
        if value < least:
            raise argparse.ArgumentTypeError(f"expected a whole number of {what}, at least {least}; got {text!r}")
        return value

    return parse


_size_arg = _whole_number("pixels", 3)
_device_count = _whole_number("devices", 1)


def _format_scale(scale) -> str:
    sx, sy = scale
    return f"{sx:g}" if sx == sy else f"{sx:g},{sy:g}"


def _describe_disc(disc) -> str:
    return (
        f"{disc.scheme} differences, {disc.boundary} boundary, scale {_format_scale(disc.scale)}"
        f" ({'left' if disc.left_handed else 'right'}-handed, y {disc.y_axis} the image)"
    )


def _size(shape) -> str:
    height, width, channels = shape
    return f"{width} x {height}, {channels} channel{'s' if channels > 1 else ''}"


# --------------------------------------------------------------------------------------------
# Checks made before any work


def _same_file(a: Path, b: Path) -> bool:
    """Whether `a` and `b` name one file: the same resolved path, or one file under two names
    (a hard or symbolic link)."""
    try:
        return a.resolve() == b.resolve() or (a.exists() and b.exists() and os.path.samefile(a, b))
    except (OSError, RuntimeError):  # a symbolic link loop
        return False


def _check_output(output, inputs, overwrite: bool) -> Path:
    """Raise unless `output` can be written: none of `inputs`, in an existing folder that takes
    files, and replacing no file unless --overwrite."""
    out = Path(output)
    for source in inputs:
        if _same_file(out, Path(source)):
            raise ValueError(f"{out}: the output would replace the input {source}; choose another output name with -o.")
    if not out.parent.exists():
        raise ValueError(
            f"{out}: the folder {out.parent} does not exist; create it first or choose another output name with -o."
        )
    return io.check_writable(out, overwrite=overwrite)


def _mask_inputs(args) -> list:
    files = [] if args.mask in ("none", "alpha") else [args.mask]
    prior = getattr(args, "depth_prior", None)
    return files if prior is None else [*files, *prior.files]


class _PriorArgument:
    """``--depth-prior FILE[,WEIGHT]``: a depth file, and its weight as a number (default 1) or a file of
    weights. Pixels whose depth is not finite weigh 0 (a sparse prior is a depth that is NaN but at
    its pixels)."""

    def __init__(self, text: str):
        path, _, weight = text.partition(",")
        if not path:
            raise argparse.ArgumentTypeError("give the depth file: --depth-prior FILE[,WEIGHT]")
        self.depth_path = Path(path)
        self.weight: float | Path
        try:
            self.weight = float(weight) if weight else 1.0
        except ValueError:
            self.weight = Path(weight)

    @property
    def files(self) -> list[Path]:
        return [self.depth_path, *([self.weight] if isinstance(self.weight, Path) else [])]

    def read(self) -> tuple[np.ndarray, np.ndarray]:
        """``(depth, weight)``, each ``(H, W)``."""
        for path in self.files:
            io.check_readable(path)
        depth = np.asarray(_normal_map.read_height(self.depth_path).height, np.float64)
        if isinstance(self.weight, Path):
            weight = np.asarray(_normal_map.read_height(self.weight).height, np.float64)
        else:
            weight = np.full(depth.shape, self.weight)
        if weight.shape != depth.shape:
            raise ValueError(f"--depth-prior: the weights {self.weight} are {weight.shape}, the depth {depth.shape}.")
        return depth, np.where(np.isfinite(depth), weight, 0.0)


def _request(args, maker=None) -> _normal_map.Request:
    """The settings the command line gives; the rest is the file's, the data's (or those of
    `maker`, pooled over a folder's maps) or the default."""
    convention = getattr(args, "convention", "auto")
    return _normal_map.Request(
        scheme=args.scheme,
        boundary=args.boundary,
        scale=getattr(args, "scale", None),
        convention=None if convention == "auto" else convention,
        x_sign=_PRIORS[getattr(args, "prior", "x+")],
        layout=args.layout,
        value_range=args.range,
        rounding=getattr(args, "rounding", None),
        alpha="mask" if args.mask == "alpha" else "ignore",
        mask=None if args.mask in ("none", "alpha") else args.mask,
        maker=maker,
    )


# --------------------------------------------------------------------------------------------
# normals


def _normals(args) -> int:
    io.check_readable(args.height)
    path = _check_output(args.output, [args.height], args.overwrite)
    heights = _normal_map.read_height(args.height)
    shape = heights.height.shape
    _echo(f"read {args.height}: {shape[1]} x {shape[0]}, {heights.source}")
    conv = args.convention
    normals, disc = _normal_map.normals_of_height(
        heights, conv, args.scheme, args.boundary, args.scale, name=args.height
    )
    _echo(f"normal map: {_describe_disc(disc)}, convention {conv}")
    _normal_map.write_normal_map(
        path,
        normals,
        bits=args.bits,
        rounding=args.rounding,
        convention=conv,
        value_range=args.range,
        disc=disc,
        overwrite=args.overwrite,
    )
    suffix = path.suffix.lower()
    if suffix in (".png", ".tif", ".tiff"):
        stored = f"{args.bits}-bit codes, rounding {args.rounding!r}"
    elif suffix == ".exr":
        stored = f"float32, {'colour (n + 1)/2' if args.range == 'unit' else 'raw -1..1'}"
    else:
        stored = "float normals -1..1"
    _echo(f"wrote {path}: {stored}; convention and discretization recorded in the file")
    return 0


# --------------------------------------------------------------------------------------------
# height (and batch)


def _reconstruct_file(map_path, output, args, *, inputs=(), echo=_echo, maker=None) -> dict:
    """Read one normal map, reconstruct it with the settings `_normal_map` decides, write the
    heights, and print what was read, decided and solved.

    `output` is checked before anything is read; `inputs` are further files it must not be;
    `maker` is what the maps of a folder that share a maker tell together (`--same-maker`).
    """
    io.check_readable(map_path)
    output = _check_output(output, [map_path, *_mask_inputs(args), *inputs], args.overwrite)
    if getattr(args, "camera", None) is not None:
        return _reconstruct_camera_file(map_path, output, args, echo=echo)
    request = _request(args, maker)
    clock = _StageClock()
    reading = _normal_map.read_map(map_path, request)
    clock.mark("read")
    nm = reading.normal_map
    encoding = f"{nm.bits}-bit codes" if nm.bits else f"{nm.dtype} {nm.value_range}"
    echo(f"read {map_path}: {_size(reading.pixel_shape)} {reading.dtype}, {encoding}, layout {nm.layout}")
    for note in nm.notes:
        echo(f"  {_in_flags(note)}")
    settings = _normal_map.decide_convention(reading, request)
    clock.mark("settings")
    if settings.identification is not None and maker is None:
        echo(f"  identified: {settings.identification.describe()}")
    if settings.detection is not None:
        echo(f"  detected convention: {settings.detection.describe()}")
    conv = settings.decided_convention
    echo(
        f"  convention {conv.value} ({_source(conv)}); {_describe_disc(settings.discretization)} "
        f"(scheme {_source(settings.scheme)}, boundary {_source(settings.boundary)}, "
        f"scale {_source(settings.scale)})"
    )
    prior = None if getattr(args, "depth_prior", None) is None else args.depth_prior.read()
    if prior is not None and prior[0].shape != tuple(reading.pixel_shape[:2]):
        raise ValueError(
            f"--depth-prior: the depth {args.depth_prior.depth_path} is {prior[0].shape[1]} x {prior[0].shape[0]}, "
            f"the map {reading.pixel_shape[1]} x {reading.pixel_shape[0]}; give a depth of the map's size."
        )
    solved = _normal_map.reconstruct_map(
        reading, settings, _method(args), boundary_height=args.boundary_height, prior=prior
    )
    clock.mark("solve")
    result = solved.result
    if solved.unusable:
        echo(
            f"  {solved.unusable} of {solved.pixels} pixels unusable (masked, transparent, z <= 0 "
            "or not finite): reconstructing with a mask"
        )
    echo(
        f"  method {result.method}: {'converged' if solved.converged else 'NOT converged'}, "
        f"{int(np.max(np.asarray(result.iterations)))} iterations, solver residual "
        f"{float(np.max(np.asarray(result.solver_residual))):.3g}"
    )
    line = f"  residuals: gradient RMS {solved.gradient_residual:.3g} (slope units)"
    misfit = result.max_consistency_residual
    if misfit is not None:
        line += f", max consistency residual {float(misfit):.3g} (height units)"
    echo(line)
    if result.reencoded is not None:
        echo(f"  re-encodes to the map's codes at {100 * float(np.min(np.asarray(result.reencoded))):.3f}% of pixels")
    # Under a mask (and no prior to fix them) each connected region keeps its own mean, not the
    # whole grid's free constants.
    masked = solved.unusable and prior is None
    constants = "one per connected region of the mask" if masked else str(len(result.root_pixels))
    echo(f"  free constants: {constants}; {result.gauge}")
    written, filled = _normal_map.write_reconstruction(
        solved, output, normalize=args.normalize, bits=args.bits, overwrite=args.overwrite
    )
    clock.mark("write")
    if filled:
        echo(
            f"  {filled} pixel(s) of unknown height written as the lowest height (a PNG has no "
            "NaN; .exr, .tif and .npy keep NaN)"
        )
    if written.offset is not None:
        echo(
            f"wrote {written.path}: {args.bits}-bit PNG, height = offset + scale * code with "
            f"offset {written.offset!r}, scale {written.scale!r} (recorded in the file)"
        )
    else:
        echo(f"wrote {written.path}: {written.source}")
    if getattr(args, "verbose", False):
        echo(f"  seconds: {clock.describe()}")
    return {
        "convention": conv.value,
        "method": result.method,
        "converged": solved.converged,
        "gradient_residual": solved.gradient_residual,
    }


def _camera_argument(text: str):
    """``--camera fx,fy,cx,cy``: a pinhole camera's intrinsics in pixels."""
    from ._camera import Camera

    try:
        fx, fy, cx, cy = (float(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError("give four numbers: --camera fx,fy,cx,cy (pixels)") from None
    try:
        return Camera(fx, fy, cx, cy)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def _reconstruct_camera_file(map_path, output, args, *, echo=_echo) -> dict:
    """``height --camera``: a camera-space normal map (OpenCV frame: x right, y down, z forward,
    normals towards the camera, stored as ``(n + 1)/2`` codes or as raw floats) to a depth map, by
    `heightrecon.reconstruct_depth`; the depth is known up to scale unless `--depth-prior` gives it."""
    from ._camera import reconstruct_depth
    from ._encoding import decode

    pixels, _ = io.read_pixels(map_path)
    if pixels.shape[-1] < 3:
        raise ValueError(f"{map_path}: a camera normal map needs three channels (x, y, z); got {pixels.shape[-1]}.")
    channels = pixels[..., :3]
    if np.dtype(channels.dtype).kind in "iu":
        normals = np.asarray(decode(channels, rounding=args.rounding or "truncate"), np.float64)
        stored = f"{np.dtype(channels.dtype).itemsize * 8}-bit codes"
    else:
        normals, stored = np.asarray(channels, np.float64), "float normals"
    length = np.linalg.norm(normals, axis=-1, keepdims=True)
    normals = normals / np.where(length > 0, length, 1)
    echo(f"read {map_path}: {normals.shape[1]} x {normals.shape[0]}, {stored}, camera frame (OpenCV)")
    prior = None if getattr(args, "depth_prior", None) is None else args.depth_prior.read()
    scheme, boundary = args.scheme or "one-sided", args.boundary or "free"
    camera = args.camera
    found = reconstruct_depth(
        normals,
        camera,
        scheme,
        boundary,
        _method(args),
        prior_depth=None if prior is None else prior[0],
        prior_weight=None if prior is None else prior[1],
    )
    result = found.log_depth
    echo(
        f"  camera fx {camera.fx:g}, fy {camera.fy:g}, cx {camera.cx:g}, cy {camera.cy:g}; log depth by "
        f"{scheme} differences, boundary {boundary}, method {result.method}"
    )
    if found.facing_away:
        echo(f"  {found.facing_away} pixel(s) with normals facing away from the camera: left out")
    echo(f"  depth {'fixed by the depth prior' if prior is not None else 'known up to scale: ' + result.gauge}")
    depth, _ = _normal_map.heights_to_write(found.depth, output, normalize=args.normalize)
    written = _normal_map.write_height(output, depth, bits=args.bits, overwrite=args.overwrite)
    echo(f"wrote {written.path}: depth")
    return {"convention": "camera", "method": result.method, "converged": bool(np.all(np.asarray(result.converged)))}


class _StageClock:
    """The wall-clock seconds of each stage of one map, for ``--verbose``."""

    def __init__(self):
        self._last = time.perf_counter()
        self.stages: list[tuple[str, float]] = []

    def mark(self, stage: str) -> None:
        now = time.perf_counter()
        self.stages.append((stage, now - self._last))
        self._last = now

    def describe(self) -> str:
        total = sum(seconds for _, seconds in self.stages)
        return ", ".join(f"{stage} {seconds:.2f}" for stage, seconds in self.stages) + f" (total {total:.2f})"


def _source(setting) -> str:
    """Where a setting came from, with the confidence of one detected from the data."""
    if setting.confidence is None:
        return setting.source
    return f"{setting.source} with confidence {setting.confidence:.2f}"


def _method(args):
    """The method of `--method`, with the settings of the reweighted methods (`--k`, `--loss`,
    `--jump-scale`), which only those methods take."""
    from ._solvers import Bilateral, Robust

    k, loss, scale = getattr(args, "k", None), getattr(args, "loss", None), getattr(args, "jump_scale", None)
    if args.method == "bilateral":
        if loss is not None or scale is not None:
            raise ValueError("--loss and --jump-scale are settings of --method robust, not bilateral; drop them.")
        return Bilateral() if k is None else Bilateral(k=k)
    if args.method == "robust":
        if k is not None:
            raise ValueError("--k is a setting of --method bilateral; for --method robust give --jump-scale.")
        return Robust(loss=loss or "cauchy", **({} if scale is None else {"scale": scale}))
    if k is not None or loss is not None or scale is not None:
        raise ValueError("--k, --loss and --jump-scale need --method bilateral (--k) or --method robust.")
    return args.method


def _height(args) -> int:
    _reconstruct_file(args.map, args.output, args)
    return 0


# --------------------------------------------------------------------------------------------
# info


def _info_height(path, pixels, info) -> int:
    """Describe a height image; non-finite pixels are counted, not an error."""
    read = _normal_map.height_from_pixels(pixels, info, path, allow_infinite=True)
    heights = read.height
    _echo(f"kind: height image; {read.source}")
    finite = np.isfinite(heights)
    if finite.any():
        _echo(f"heights: {heights[finite].min():.6g} .. {heights[finite].max():.6g}")
    if not finite.all():
        unknown = int(np.count_nonzero(np.isnan(heights)))
        infinite = int(np.count_nonzero(np.isinf(heights)))
        _echo(
            f"invalid pixels: {unknown + infinite} of {heights.size} ({unknown} unknown (NaN), "
            f"{infinite} infinite: replace those before `heightrecon normals`)"
        )
    return 0


def _info_not_normal(path, pixels, info, args) -> int:
    try:
        source = f"; as a height image: {_normal_map.height_from_pixels(pixels, info, path).source}"
    except ValueError:
        source = ""
    hint = "" if args.mask != "none" else "; if only a background is not, pass --mask"
    _echo(f"kind: not a normal map (the pixels are not unit vectors with z > 0{hint}){source}")
    return 0


def _info(args) -> int:
    path = Path(args.file)
    pixels, info = io.read_pixels(path)
    channels = ", ".join(info.get("channels", ())) or "?"
    _echo(f"file: {path}")
    _echo(f"size: {_size(pixels.shape)} ({channels}), {pixels.dtype}")
    chunks = info.get("png:colour_chunks")
    if chunks is not None:
        _echo(f"colour tags: {', '.join(chunks) if chunks else 'none'}")
    if _normal_map.is_height_image(pixels, info):
        return _info_height(path, pixels, info)
    request = _request(args)
    nm = _normal_map.decode_pixels(path, pixels, info, request)
    if not nm.plausible:
        return _info_not_normal(path, pixels, info, args)
    encoding = f"{nm.bits}-bit codes" if nm.bits else f"{nm.dtype}, range {nm.value_range}"
    _echo(f"kind: normal map, {encoding}, layout {nm.layout}")
    for note in nm.notes:
        _echo(f"  {_in_flags(note)}")
    if nm.srgb == "looks":
        _echo("  looks sRGB-encoded (neutral ≈ 188): re-export as linear data")
    found = _normal_map.inspect_map(path, nm, request)
    scheme, boundary = found.settings.scheme.value, found.settings.boundary.value
    if found.detection is None:
        _echo(
            f"detected convention: none: detection with {scheme} differences needs a map of at "
            f"least {found.need} x {found.need} pixels (this one is {nm.shape[1]} x "
            f"{nm.shape[0]}): the handedness and the y axis show only in how x and y slopes agree"
        )
    else:
        _echo(f"detected convention ({scheme}, {boundary}): {found.detection.describe()}")
    _echo(f"identified: {found.identification.describe()}")
    for note in found.identification.notes:
        _echo(f"  {_in_flags(note)}")
    if found.recorded is not None:
        _echo(f"recorded convention: {found.recorded}")
    for key in (io.SCHEME_KEY, io.BOUNDARY_KEY, io.SIGMA_KEY, io.ROUNDING_KEY):
        if key in nm.metadata:
            _echo(f"recorded {key.split(':')[1]}: {nm.metadata[key]}")
    _echo(f"invalid pixels: {found.invalid} of {nm.valid.size} ({100 * found.invalid / nm.valid.size:.2f} %)")
    return 0


# --------------------------------------------------------------------------------------------
# batch


@contextlib.contextmanager
def _progress(total: int, *, quiet: bool):
    """A tqdm progress bar on stderr while it is a terminal; none when it is piped or logged, or
    with --quiet."""
    from tqdm import tqdm

    with tqdm(
        total=total, file=sys.stderr, disable=True if quiet else None, unit="map", leave=False, dynamic_ncols=True
    ) as bar:
        yield bar


def _output_folder(out: Path, flag: str) -> Path:
    """Create the output folder of `flag` (and those above it) if missing; raise if it cannot be."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out}: is a file, not a folder; choose another {flag}.")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise ValueError(
            f"{out}: cannot create the output folder ({error.strerror or error}); choose another {flag}."
        ) from None
    return out


def _batch(args) -> int:
    folder, out = Path(args.in_dir), Path(args.output)
    if not folder.is_dir():
        raise ValueError(f"{folder}: not a folder; pass the folder that holds the normal maps.")
    maps = sorted(
        p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in io.SUFFIXES and not p.name.startswith(".")
    )
    if not maps:
        raise ValueError(f"{folder}: no normal maps ({', '.join(io.SUFFIXES)}) in this folder.")
    import jax  # after the compilation cache is set up (`main`)

    devices = _batch_devices(args.devices)
    targets = _batch_targets(maps, out, "." + args.format)
    _output_folder(out, "-o")
    failed = []
    written = 0
    maker = _same_maker(maps, args) if args.same_maker else None
    # Each map's warnings are kept with its report, so that maps solved side by side on several
    # devices still print in the folder's order.
    captured = threading.local()
    with _progress(len(maps), quiet=args.quiet) as bar, warnings.catch_warnings():

        def say(text: str, file=None) -> None:  # above the bar, which is drawn again below
            file = file or sys.stdout
            with bar.external_write_mode(file=file):
                print(text, file=file, flush=True)

        def show(message, *_, **__) -> None:
            held = getattr(captured, "lines", None)
            if held is None:
                say(_warning_line(message), sys.stderr)
            else:
                held.append(_warning_line(message))

        warnings.showwarning = show
        free = queue.SimpleQueue()
        for device in devices:
            free.put(device)

        def solve(path: Path) -> _BatchReport:
            device = free.get()
            name = f"{device.platform}:{device.id}"
            captured.lines = []
            lines = []
            target = targets[path]
            try:
                with jax.default_device(device):
                    summary = _reconstruct_file(path, target, args, inputs=maps, echo=lines.append, maker=maker)
                return _BatchReport(path, target, name, summary, None, lines, captured.lines)
            except (ValueError, OSError) as error:
                return _BatchReport(path, target, name, None, error, lines, captured.lines)
            finally:
                captured.lines = None
                free.put(device)

        with concurrent.futures.ThreadPoolExecutor(len(devices)) as pool:
            for report in pool.map(solve, maps):
                bar.set_postfix_str(report.path.name)
                bar.update()
                for line in report.warnings:
                    say(line, sys.stderr)
                if report.error is not None:
                    failed.append((report.path.name, str(report.error)))
                    say(_error_line(report.error), sys.stderr)
                    continue
                written += 1
                summary = report.summary
                assert summary is not None
                say(
                    f"{report.path.name} -> {report.target}: convention {summary['convention']}, method "
                    f"{summary['method']}, gradient RMS {summary['gradient_residual']:.3g}"
                    + ("" if summary["converged"] else ", NOT converged")
                    + (f", device {report.device}" if len(devices) > 1 else "")
                )
                if args.verbose:
                    for line in report.lines:
                        say("  " + line)
    _echo(
        f"batch: {written} of {len(maps)} map(s) written to {out}"
        + (f" by {len(devices)} devices" if len(devices) > 1 else "")
        + (f"; {len(failed)} failed: {', '.join(name for name, _ in failed)}" if failed else "")
    )
    return EXIT_SOME_FAILED if failed else 0


def _batch_targets(maps: list[Path], out: Path, suffix: str) -> dict[Path, Path]:
    """Each map's height file in `out`: ``<name>_height<suffix>``, or ``<name>_<type>_height<suffix>``
    for maps that share a name (``bricks.png`` and ``bricks.exr``), which would otherwise write one
    file, the second refused or, with --overwrite, replacing the first. Names that differ only in
    case count as one, as they are on case-insensitive file systems."""

    def key(path: Path) -> str:
        return path.name.lower()

    names = {path: f"{path.stem}_height{suffix}" for path in maps}
    shared = collections.Counter(key(Path(name)) for name in names.values())
    for path, name in names.items():
        if shared[key(Path(name))] > 1:
            names[path] = f"{path.stem}_{path.suffix.lstrip('.').lower()}_height{suffix}"
    clashes = collections.defaultdict(list)
    for path, name in names.items():
        clashes[key(Path(name))].append(path.name)
    clash = next((inputs for inputs in clashes.values() if len(inputs) > 1), None)
    if clash is not None:
        raise ValueError(f"{', '.join(clash)}: these maps would write one height file; rename one of them.")
    renamed = [path for path in maps if names[path] != f"{path.stem}_height{suffix}"]
    if renamed:
        _echo(
            "batch: maps that share a name are written with their file type in the name: "
            + ", ".join(f"{path.name} -> {names[path]}" for path in renamed)
        )
    return {path: out / name for path, name in names.items()}


class _BatchReport(NamedTuple):
    """What one map of a batch gave: its summary, or the error that stopped it."""

    path: Path
    target: Path
    device: str  # platform:id
    summary: dict | None
    error: Exception | None
    lines: list[str]
    warnings: list[str]


def _batch_devices(count: int | None) -> list:
    """The first `count` local devices (all of them by default), each solving one map at a time."""
    import jax

    local = jax.local_devices()
    if count is None:
        return local
    if count > len(local):
        raise ValueError(
            f"--devices {count}: this machine has {len(local)} {local[0].platform} device(s); "
            f"pass --devices {len(local)} or fewer."
        )
    return local[:count]


def _same_maker(maps: list[Path], args):
    """`identify` on each map that reads, pooled (`pool`): one summary for the folder, printed
    before the maps are reconstructed with it."""
    from ._identify import pool

    found = []
    with _progress(len(maps), quiet=args.quiet) as bar, warnings.catch_warnings():
        warnings.simplefilter("ignore")  # each map's own doubts are pooled, not repeated
        for path in maps:
            bar.set_postfix_str(f"identifying {path.name}")
            try:
                request = _request(args)
                reading = _normal_map.read_map(path, request)
                found.append(_normal_map.identify_map(reading.normal_map, reading.settings.scale.value, request.x_sign))
            except (ValueError, OSError):
                pass  # reported when the map is reconstructed
            finally:
                bar.update()
    if not found:
        return None
    pooled = pool(found)
    _echo(f"same maker: identified over {len(found)} map(s): {pooled.describe()}")
    for note in pooled.notes[1:]:
        _echo(f"  {_in_flags(note)}")
    return pooled


# --------------------------------------------------------------------------------------------
# demo


def _demo(args) -> int:
    from ._demo import run_demo

    run_demo(_output_folder(Path(args.out), "--out"), size=args.size, overwrite=args.overwrite)
    return 0


# --------------------------------------------------------------------------------------------
# Parser


_SCHEMES, _BOUNDARIES, _ROUNDINGS = get_args(Scheme), get_args(Boundary), get_args(Rounding)
_LAYOUTS, _RANGES = get_args(_normal_map.Layout), get_args(_normal_map.ValueRange)
#: File types of height images that batch writes.
_FORMATS = tuple(suffix.lstrip(".") for suffix in io.SUFFIXES)


def _add_discretization(parser, *, defaults: bool) -> None:
    scheme, boundary = _normal_map.DEFAULT_SCHEME, _normal_map.DEFAULT_BOUNDARY
    scale = _normal_map.DEFAULT_SCALE
    hint = (
        " (default: %(default)s)"
        if defaults
        else " (default: recorded in the file, else identified from the map, else %s)"
    )
    parser.add_argument(
        "--scheme",
        choices=_SCHEMES,
        default=scheme if defaults else None,
        help="finite differences: one-sided (Eq 3), centred (Eq 5), or another tool's operator: "
        "sobel, scharr, prewitt, spectral (wrap only)" + (hint if defaults else hint % scheme),
    )
    parser.add_argument(
        "--boundary",
        choices=_BOUNDARIES,
        default=boundary if defaults else None,
        help="boundary rule: wrap (Eq 8/11), extrapolate (Eq 7/10), duplicate (Eq 9), free"
        + (hint if defaults else hint % boundary),
    )
    parser.add_argument(
        "--scale",
        type=_scale_arg,
        default=scale if defaults else None,
        metavar="S[,SY]",
        help="the scales σx, σy multiplying the differences (Eq 4, 6); the seed's example uses 4; "
        "no map can tell it"
        + (" (default: %s)" if defaults else " (default: recorded in the file, else %s)")
        % _format_scale(scale),
    )


def _add_reading(parser) -> None:
    parser.add_argument(
        "--layout",
        choices=_LAYOUTS,
        default="auto",
        help="channels: rgb, rg (x, y as in BC5) or ag (x in alpha, y in green as in "
        "DXT5nm); z is rebuilt for two-channel maps (default: %(default)s)",
    )
    parser.add_argument(
        "--range",
        choices=_RANGES,
        default="auto",
        help="float maps: unit (colour 0..1) or signed (raw -1..1) (default: %(default)s)",
    )
    parser.add_argument(
        "--mask",
        default="none",
        metavar="none|alpha|FILE",
        help="pixels that belong to the map: alpha (opaque pixels) or an image whose "
        "nonzero pixels (first channel) are inside; the background outside is left "
        "out of every decision and of the reconstruction (default: %(default)s)",
    )


def _add_height_options(parser) -> None:
    _add_reading(parser)
    parser.add_argument(
        "--rounding",
        choices=_ROUNDINGS,
        default=None,
        help="how the maker quantized 8/16-bit maps: truncate (the seed's) or round "
        "(glTF, Blender, Unity) (default: recorded in the file, else truncate)",
    )
    parser.add_argument(
        "--convention",
        type=_convention_or_auto,
        default="auto",
        metavar="NAME|SPEC|auto",
        help="opengl, directx, seed, a spec such as y-x+z+, or auto: recorded in the "
        "file, else detected from the map (default: %(default)s)",
    )
    parser.add_argument(
        "--prior",
        choices=tuple(_PRIORS),
        default="x+",
        help="for auto: flipping both x and y gives the map of -h, which no data can "
        "tell apart; x+ picks opengl/directx, x- the seed's left-handed reading "
        "(default: %(default)s)",
    )
    _add_discretization(parser, defaults=False)
    parser.add_argument(
        "--method",
        type=_METHOD,
        default="auto",
        metavar="METHOD",
        help="reconstruction method: auto (the exact transform where one solves the "
        "problem, else cg) or a name of heightrecon.METHODS (default: %(default)s)",
    )
    parser.add_argument(
        "--k",
        type=float,
        default=None,
        metavar="K",
        help="with --method bilateral: how sharply a pixel's slope is given to the smoother of its two "
        "differences (bilateral normal integration's k; default 2)",
    )
    parser.add_argument(
        "--loss",
        choices=("cauchy", "huber"),
        default=None,
        help="with --method robust: the robust loss (default cauchy)",
    )
    parser.add_argument(
        "--jump-scale",
        type=float,
        default=None,
        metavar="C",
        help="with --method robust: the slope residual beyond which a difference counts as a jump (default 0.2)",
    )
    parser.add_argument(
        "--boundary-height",
        type=float,
        default=None,
        metavar="VALUE",
        help="hold the first and last rows and columns at this height (a Dirichlet boundary, "
        "solved by dst or cg; not with wrap-around)",
    )
    parser.add_argument(
        "--camera",
        type=_camera_argument,
        default=None,
        metavar="FX,FY,CX,CY",
        help="the map holds camera-space normals (OpenCV frame: x right, y down, z forward, towards the "
        "camera) of a pinhole camera with these intrinsics in pixels: write its depth (up to scale)",
    )
    parser.add_argument(
        "--depth-prior",
        type=_PriorArgument,
        default=None,
        metavar="FILE[,WEIGHT]",
        help="a depth prior (screened Poisson): a depth file of the map's size and its weight, a "
        "number (default 1) or a file of weights; pixels whose depth is NaN weigh 0",
    )
    parser.add_argument("--normalize", action="store_true", help="rescale the heights to 0..1 before writing")
    parser.add_argument(
        "--bits", type=int, choices=(8, 16), default=16, help="bits of a PNG height image (default: %(default)s)"
    )
    parser.add_argument("--overwrite", action="store_true", help="replace existing output files")


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    debug = _Parser(add_help=False)
    debug.add_argument(
        "--debug", action="store_true", default=argparse.SUPPRESS, help="show Python tracebacks on errors"
    )
    parser = _Parser(
        prog="heightrecon",
        description="Reconstruct height fields from normal maps with the discretization that made them.",
    )
    parser.add_argument("--debug", action="store_true", help="show Python tracebacks on errors")
    parser.add_argument("--version", action="version", version=f"heightrecon {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def command(
        name: str,
        run,
        summary: str,
        description: str,
        reads: tuple[str, str] | None = None,
        writes: str | None = None,
        metavars: tuple[str | None, str | None] = (None, None),
    ) -> argparse.ArgumentParser:
        """A subcommand that reads the positional `reads` (name, help) and, given `writes`, the
        file or folder named by -o; `metavars` names the two in the usage line."""
        made = sub.add_parser(name, parents=[debug], help=summary, description=description)
        if reads is not None:
            made.add_argument(reads[0], help=reads[1], metavar=metavars[0])
        if writes is not None:
            made.add_argument("-o", "--output", required=True, help=writes, metavar=metavars[1])
        made.set_defaults(run=run)
        return made

    normals = command(
        "normals",
        _normals,
        "height image -> normal map",
        "Make a normal map from a height image (one channel; a colour image is turned "
        "into its intensity, as in the seed's example). Heights of 16-bit PNGs written by "
        "heightrecon are read with their recorded offset and scale.",
        ("height", "height image (.png, .tif, .exr, .npy)"),
        "normal map to write (.png, .tif, .exr, .npy)",
    )
    _add_discretization(normals, defaults=True)
    normals.add_argument(
        "--convention",
        type=_convention_arg,
        default="opengl",
        metavar="NAME|SPEC",
        help="opengl, directx, seed or a spec such as y-x+z+ (default: %(default)s)",
    )
    normals.add_argument(
        "--bits", type=int, choices=(8, 16), default=8, help="bits per channel of PNG/TIFF maps (default: %(default)s)"
    )
    normals.add_argument(
        "--rounding",
        choices=_ROUNDINGS,
        default="truncate",
        help="quantization: truncate (the seed's) or round (glTF, Blender, Unity) (default: %(default)s)",
    )
    normals.add_argument(
        "--range",
        choices=tuple(r for r in _RANGES if r != "auto"),
        default="unit",
        help="EXR maps: colour 0..1 or raw -1..1 (default: %(default)s)",
    )
    normals.add_argument("--overwrite", action="store_true", help="replace an existing output file")

    height = command(
        "height",
        _height,
        "normal map -> height image",
        "Reconstruct the height field of a normal map and write it as a 16-bit PNG "
        "(offset and scale recorded), float EXR/TIFF or .npy. Prints what was detected, the "
        "solver status and the residuals.",
        ("map", "normal map (.png, .tif, .exr, .npy)"),
        "height image to write",
    )
    height.add_argument(
        "-v", "--verbose", action="store_true", help="print the seconds each stage took (read, settings, solve, write)"
    )
    _add_height_options(height)

    info = command(
        "info",
        _info,
        "describe an image file",
        "Size, channels, type, encoding guess, detected convention and fraction of "
        "invalid pixels of a normal map; range and scaling of a height image.",
        ("file", "image (.png, .tif, .exr, .npy)"),
    )
    _add_reading(info)
    info.add_argument(
        "--scheme",
        choices=_SCHEMES,
        default=None,
        help=f"scheme assumed by the detection (default: recorded in the file, else {_normal_map.DEFAULT_SCHEME})",
    )
    info.add_argument(
        "--boundary",
        choices=_BOUNDARIES,
        default=None,
        help=f"boundary assumed by the detection (default: recorded in the file, else {_normal_map.DEFAULT_BOUNDARY})",
    )

    batch = command(
        "batch",
        _batch,
        "every normal map in a folder -> height images",
        "Reconstruct every normal map in IN_DIR into OUT_DIR/<name>_height.<format> "
        "(<name>_<type>_height.<format> for maps that share a name, such as a.png and a.exr; "
        "OUT_DIR is created if missing). A bad file is reported and skipped; the exit status is 1 "
        "if any failed.",
        ("in_dir", "folder of normal maps"),
        "folder for the heights",
        ("IN_DIR", "OUT_DIR"),
    )
    batch.add_argument("--format", choices=_FORMATS, default="png", help="height file format (default: %(default)s)")
    batch.add_argument("-v", "--verbose", action="store_true", help="print the full report of each map")
    batch.add_argument(
        "--same-maker",
        action="store_true",
        help="the maps share a maker: identify its convention, scheme, boundary and rounding from all "
        "of them together (printed once), and read every map with them",
    )
    batch.add_argument(
        "--devices",
        type=_device_count,
        default=None,
        metavar="N",
        help="solve maps side by side on the first N local devices, one map each at a time (default: "
        "all of them; with XLA_FLAGS=--xla_force_host_platform_device_count=N the CPU counts as N)",
    )
    batch.add_argument(
        "-q",
        "--quiet",
        action="store_true",
        help="no progress bar (there is none either when stderr is not a terminal)",
    )
    _add_height_options(batch)

    demo = command(
        "demo",
        _demo,
        "run the main job on built-in procedural bricks",
        "Make an 8-bit normal map of procedural bricks the seed's way, reconstruct it, "
        "print the errors and write the normal map (with its settings recorded) and 16-bit height "
        "PNGs.",
    )
    demo.add_argument("--out", default="heightrecon-demo", help="output folder (default: %(default)s)")
    demo.add_argument(
        "--size", type=_size_arg, default=256, help="image size in pixels, at least 3 (default: %(default)s)"
    )
    demo.add_argument("--overwrite", action="store_true", help="replace existing output files")
    return parser


# --------------------------------------------------------------------------------------------
# Running


def _warning_line(message) -> str:
    return f"heightrecon: warning: {_in_flags(str(message))}"


def _error_line(error) -> str:
    return f"heightrecon: error: {_in_flags(str(error))}"


def _show_warning(message, category, filename, lineno, file=None, line=None):
    print(_warning_line(message), file=sys.stderr, flush=True)


def _fail(error) -> int:
    print(_error_line(error), file=sys.stderr, flush=True)
    return EXIT_USER_ERROR


def _silence_stdout() -> None:
    """Point stdout at the null device after its reader went away, so that the final flush at
    exit does not fail once more (the recipe of the Python docs on SIGPIPE)."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, ValueError, OSError):  # replaced by an object without a descriptor
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, fd)
    os.close(devnull)


#: Where the command line keeps the programs it compiled, so that a later run loads them instead of
#: compiling again; ``off`` turns the cache off.
CACHE_VARIABLE = "HEIGHTRECON_CACHE_DIR"


def _use_compilation_cache() -> None:
    """Point JAX's persistent compilation cache at ``$HEIGHTRECON_CACHE_DIR`` (default
    ``$XDG_CACHE_HOME/heightrecon/jax``, else ``~/.cache/heightrecon/jax``) for this process.

    JAX reads the setting when it is imported, so this applies to a command line that has not
    imported it yet (its own process), not to `main` called from a program that has. A cache that
    cannot be written is skipped by JAX; the run does not depend on it."""
    if "jax" in sys.modules or "JAX_COMPILATION_CACHE_DIR" in os.environ:
        return
    folder = os.environ.get(CACHE_VARIABLE)
    if folder == "off":
        return
    if not folder:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        folder = os.path.join(base, "heightrecon", "jax")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = folder
    # Programs that compile in under a tenth of a second are not worth a file each.
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.1")


def _run(argv) -> int:
    try:
        args = build_parser().parse_args(argv)
    except _UsageError as error:
        return _fail(error)
    _use_compilation_cache()
    debug = getattr(args, "debug", False)
    try:
        with warnings.catch_warnings():
            warnings.showwarning = _show_warning
            warnings.simplefilter("always", UserWarning)  # every map's warning, not only the first
            return args.run(args)
    except BrokenPipeError:
        raise
    except (ValueError, OSError) as error:
        if debug:
            traceback.print_exc()
        return _fail(error)
    except KeyboardInterrupt:
        print("heightrecon: interrupted", file=sys.stderr)
        return 130
    except Exception as error:  # a bug: say so in one line; --debug shows where
        if debug:
            traceback.print_exc()
        print(
            f"heightrecon: error: internal error ({type(error).__name__}: {error}); please "
            "report it with the output of --debug.",
            file=sys.stderr,
            flush=True,
        )
        return EXIT_INTERNAL_ERROR


def main(argv=None) -> int:
    """Run the command line on `argv` (default: ``sys.argv[1:]``); return the exit status."""
    try:
        return _run(argv)
    except BrokenPipeError:
        _silence_stdout()
        return EXIT_BROKEN_PIPE


if __name__ == "__main__":
    sys.exit(main())
