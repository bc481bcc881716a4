"""The `heightrecon` command line: normals, height, info, batch and demo.

Every user error ends with one line ``heightrecon: error: ...`` on stderr, naming the file and the
fix in the command line's own words (its flags, not the library's keywords), and exit status 2
(``--debug`` shows the traceback); `batch` exits with 1 if some files failed. Outputs are checked
before any work (folder, existing file, output equal to an input) and never replace a file
without ``--overwrite``. A closed stdout (``heightrecon info map.png | head -2``) ends the run
quietly with status 141, as a shell reports a program stopped by SIGPIPE.

JAX is imported only by the commands that compute, so ``--help`` and errors about files answer at
once.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import sys
import traceback
import warnings
from pathlib import Path

import numpy as np

EXIT_USER_ERROR = 2
EXIT_SOME_FAILED = 1
EXIT_INTERNAL_ERROR = 70  # sysexits' EX_SOFTWARE: a bug, not the user's input
EXIT_BROKEN_PIPE = 141  # 128 + SIGPIPE

_SCHEMES = ("one-sided", "centred")
_BOUNDARIES = ("wrap", "extrapolate", "duplicate", "free")
_METHODS = ("auto", "telescoping", "fft", "dct", "cg")
_DEFAULTS = {"scheme": "centred", "boundary": "wrap", "scale": (1.0, 1.0)}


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
    "method": "--method",
    "overwrite": "--overwrite",
    "rounding": "--rounding",
    "scale": "--scale",
    "scheme": "--scheme",
    "value_range": "--range",
}
#: Keyword values that the flag spells differently; an empty spelling is the bare flag.
_FLAG_VALUE = {("alpha", "mask"): "alpha", ("alpha", "ignore"): "none", ("overwrite", "True"): ""}
_KEYWORD = re.compile(r"(?<![\w/.-])(%s)=('[^']*'|\"[^\"]*\"|[\w+-]+(?:\.\d+)?)?"
                      % "|".join(_FLAG_OF_KEYWORD))


def _in_flags(message: str) -> str:
    """`message` with the library's ``keyword=value`` spellings replaced by flags:
    ``rounding='round'`` → ``--rounding round``, ``overwrite=True`` → ``--overwrite``,
    ``alpha='mask'`` → ``--mask alpha``, ``value_range=`` → ``--range``."""

    def flag(match: re.Match) -> str:
        keyword, value = match.group(1), (match.group(2) or "").strip("'\"")
        value = _FLAG_VALUE.get((keyword, value), value)
        return f"{_FLAG_OF_KEYWORD[keyword]} {value}".rstrip()

    return _KEYWORD.sub(flag, message)


@contextlib.contextmanager
def _about(path):
    """Name `path` in the `ValueError`s raised inside that do not name it yet."""
    try:
        yield
    except ValueError as error:
        message = str(error)
        if str(path) in message:
            raise
        if message[1:2].islower():
            message = message[0].lower() + message[1:]
        raise ValueError(f"{path}: {message}") from error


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
            f"expected a positive number or a pair 'SX,SY', such as 4 or 4,2; got {text!r}")
    return values[0], values[1]


def _convention_arg(text: str):
    from .conventions import as_convention

    try:
        return as_convention(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def _convention_or_auto(text: str):
    return "auto" if text.strip().lower() == "auto" else _convention_arg(text)


def _size_arg(text: str) -> int:
    try:
        size = int(text)
    except ValueError:
        size = 0
    if size < 3:
        raise argparse.ArgumentTypeError(f"expected a whole number of pixels, at least 3; got {text!r}")
    return size


def _format_scale(scale) -> str:
    sx, sy = scale
    return f"{sx:g}" if sx == sy else f"{sx:g},{sy:g}"


def _describe_disc(disc) -> str:
    return (f"{disc.scheme} differences, {disc.boundary} boundary, scale {_format_scale(disc.scale)}"
            f" ({'left' if disc.left_handed else 'right'}-handed, y {disc.y_axis} the image)")


def _size(pixels) -> str:
    height, width, channels = pixels.shape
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
    from .io import check_writable

    out = Path(output)
    for source in inputs:
        if _same_file(out, Path(source)):
            raise ValueError(f"{out}: the output would replace the input {source}; choose "
                             "another output name with -o.")
    if not out.parent.exists():
        raise ValueError(f"{out}: the folder {out.parent} does not exist; create it first or "
                         "choose another output name with -o.")
    return check_writable(out, overwrite=overwrite)


def _min_samples(scheme: str) -> int:
    from ._discretization import MIN_SAMPLES

    return MIN_SAMPLES[scheme]


def _check_size(path, shape, scheme: str, boundary: str, what: str = "map") -> None:
    """Raise, saying why and what to do, if an image of `shape` ``(H, W)`` is too small for
    `scheme` and `boundary` (`what` is "map" or "height image")."""
    from ._discretization import STRIP_BOUNDARIES, fits_axis

    height, width = shape
    if all(fits_axis(scheme, boundary, n) for n in shape) and max(shape) > 1:
        return
    need, least = _min_samples(scheme), _min_samples("one-sided")
    size = f"{path}: the {what} is {width} x {height} pixels"
    if min(height, width) == 1:
        if max(height, width) == 1:
            raise ValueError(f"{size}, a single sample with no differences to reconstruct from; "
                             f"use a {what} of at least {least} x {least} pixels.")
        axis = "high" if height == 1 else "wide"
        if boundary not in STRIP_BOUNDARIES:
            raise ValueError(f"{size}: a {what} 1 pixel {axis} has no neighbours for --boundary "
                             f"{boundary} to extrapolate from; pass --boundary free (no "
                             "differences across the strip).")
    text = (f"{size}, but {scheme} differences need at least {need} pixels along each axis "
            "(or exactly 1 with --boundary free or wrap)")
    if min(height, width) >= least or min(height, width) == 1:
        made = " if the map was made by one-sided differences" if what == "map" else ""
        raise ValueError(f"{text}; pass --scheme one-sided{made}.")
    raise ValueError(f"{text}; use a {what} of at least {least} x {least} pixels.")


def _read_mask(spec: str, map_path, shape) -> np.ndarray | None:
    """The pixels of --mask FILE whose first channel is nonzero; `None` for none and alpha."""
    if spec in ("none", "alpha"):
        return None
    from .io import read_image

    pixels = read_image(spec)
    if pixels.shape[:2] != tuple(shape):
        raise ValueError(f"{spec}: the mask is {pixels.shape[1]} x {pixels.shape[0]} but the map is "
                         f"{shape[1]} x {shape[0]} ({map_path}); pass a mask of the map's size.")
    inside = pixels[..., 0] > 0
    if not inside.any():
        raise ValueError(f"{spec}: the mask selects no pixel (every pixel is 0); its nonzero pixels "
                         "are the ones reconstructed.")
    return inside


def _mask_inputs(args) -> list:
    return [] if args.mask in ("none", "alpha") else [args.mask]


# --------------------------------------------------------------------------------------------
# normals


def _normals(args) -> int:
    from . import io

    io.check_readable(args.height)
    path = _check_output(args.output, [args.height], args.overwrite)
    heights = io.read_height(args.height)
    shape = heights.height.shape
    _echo(f"read {args.height}: {shape[1]} x {shape[0]}, {heights.source}")
    _check_size(args.height, shape, args.scheme, args.boundary, "height image")
    unknown = int(np.count_nonzero(~np.isfinite(heights.height)))
    if unknown:
        raise ValueError(f"{args.height}: {unknown} height value(s) are unknown (NaN); a normal map "
                         "needs a height at every pixel, so fill them first.")
    from ._forward import normals_from_height

    conv = args.convention
    disc = conv.discretization(args.scheme, args.boundary, args.scale)
    with _about(args.height):
        normals = np.asarray(normals_from_height(heights.height, disc))
    _echo(f"normal map: {_describe_disc(disc)}, convention {conv}")
    io.write_normal_map(path, normals, bits=args.bits, rounding=args.rounding, convention=conv,
                        value_range=args.range, disc=disc, overwrite=args.overwrite)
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


def _damaged(key: str, value, flag: str) -> ValueError:
    return ValueError(f"the file's {key} metadata {value!r} is damaged; pass --{flag}.")


def _setting(args, name, metadata, key, parse=str):
    """A discretization setting: given on the command line, recorded in the file, or the default."""
    value = getattr(args, name)
    if value is not None:
        return value, "given"
    if key in metadata:
        allowed = {"scheme": _SCHEMES, "boundary": _BOUNDARIES}.get(name)
        try:
            recorded = parse(metadata[key])
            if allowed is not None and recorded not in allowed:
                raise ValueError(recorded)
        except (ValueError, argparse.ArgumentTypeError):
            raise _damaged(key, metadata[key], name) from None
        return recorded, "recorded in the file"
    return _DEFAULTS[name], "default"


def _metadata(info: dict) -> dict:
    return {k: v for k, v in info.items() if str(k).startswith("heightrecon:")}


def _decode(map_path, pixels, info, args, mask):
    """The `NormalMap` of `pixels` read as the options say; an implausible one is an error."""
    from . import io

    alpha = "mask" if args.mask == "alpha" else "ignore"
    with _about(map_path):
        return io.normal_map_from_pixels(pixels, layout=args.layout, value_range=args.range,
                                         rounding=getattr(args, "rounding", None), alpha=alpha,
                                         mask=mask, info=info, path=map_path)


def _not_a_normal_map(map_path, nm, args) -> ValueError:
    options = "--layout" + (" and --range" if nm.bits is None else "")
    masks = "--mask alpha or --mask FILE" if len(nm.channels) == 4 else "--mask FILE"
    background = "" if args.mask != "none" else f", or pass {masks} if only a background is not"
    return ValueError(f"{map_path}: the pixels do not decode to unit normals with z > 0 (is this a "
                      f"normal map?); check {options}{background}.")


def _convention(map_path, nm, args, scheme, boundary, scale, echo):
    """The convention given, recorded in the file, or detected; and where it came from."""
    from . import io
    from .conventions import as_convention, detect_convention

    if args.convention != "auto":
        return args.convention, "given"
    if io.CONVENTION_KEY in nm.metadata:
        with _about(map_path):
            try:
                return as_convention(nm.metadata[io.CONVENTION_KEY]), "recorded in the file"
            except ValueError:
                raise _damaged(io.CONVENTION_KEY, nm.metadata[io.CONVENTION_KEY], "convention") from None
    with _about(map_path):
        found = detect_convention(nm.normals, scheme=scheme, boundary=boundary, scale=scale,
                                  valid=nm.valid, x_sign=1 if args.prior == "x+" else -1)
    echo(f"  detected convention: {found.describe()}")
    if not np.isfinite(found.curl) or found.confidence < 0.5:
        warnings.warn(f"{map_path}: the convention cannot be told from this map (confidence "
                      f"{found.confidence:.2f}); pass --convention.", UserWarning, stacklevel=2)
    return found.convention, "detected"


def _solve(map_path, normals, valid, disc, args, bits, echo):
    from ._reconstruct import reconstruct

    invalid = int(np.count_nonzero(~valid))
    if invalid == valid.size:
        raise ValueError(f"{map_path}: no pixel is usable (each is masked, transparent, has z <= 0 "
                         "or is not finite); check --convention and --mask.")
    if invalid:
        echo(f"  {invalid} of {valid.size} pixels unusable (masked, transparent, z <= 0 or not finite): "
             "reconstructing with a mask")
    with _about(map_path):
        result = reconstruct(normals, disc, method=args.method, mask=valid if invalid else None,
                             bits=bits)
    converged = bool(np.all(np.asarray(result.converged)))
    echo(f"  method {result.method}: {'converged' if converged else 'NOT converged'}, "
         f"{int(np.max(np.asarray(result.iterations)))} iterations, solver residual "
         f"{float(np.max(np.asarray(result.solver_residual))):.3g}")
    line = f"  residuals: gradient RMS {float(np.max(np.asarray(result.gradient_residual))):.3g} (slope units)"
    if result.row_residuals is not None:
        line += f", max consistency residual {float(result.max_consistency_residual):.3g} (height units)"
    echo(line)
    echo(f"  free constants: {len(result.root_pixels)}; {result.gauge}")
    if not converged:
        warnings.warn(f"{map_path}: the solver did not converge; the heights are approximate.",
                      UserWarning, stacklevel=2)
    return result, converged


def _heights_to_write(result, output, normalize: bool, echo) -> np.ndarray:
    height = np.asarray(result.height, np.float64)
    unknown = np.isnan(height)
    if normalize and not unknown.all():
        lo, hi = float(np.nanmin(height)), float(np.nanmax(height))
        height = (height - lo) / (hi - lo) if hi > lo else np.where(unknown, np.nan, 0.0)
    if unknown.any() and Path(output).suffix.lower() == ".png":
        fill = float(np.nanmin(height)) if not unknown.all() else 0.0
        height = np.where(unknown, fill, height)
        echo(f"  {int(np.count_nonzero(unknown))} pixel(s) of unknown height written as the lowest "
             "height (a PNG has no NaN; .exr, .tif and .npy keep NaN)")
    return height


def _reconstruct_file(map_path, output, args, *, inputs=(), echo=_echo) -> dict:
    """Read one normal map, pick its convention, reconstruct and write the heights.

    `output` is checked before anything is read; `inputs` are further files it must not be.
    """
    from . import io

    io.check_readable(map_path)
    output = _check_output(output, [map_path, *_mask_inputs(args), *inputs], args.overwrite)
    pixels, info = io.read_pixels(map_path)
    md = _metadata(info)
    with _about(map_path):
        scheme, scheme_from = _setting(args, "scheme", md, io.SCHEME_KEY)
        boundary, boundary_from = _setting(args, "boundary", md, io.BOUNDARY_KEY)
        scale, scale_from = _setting(args, "scale", md, io.SIGMA_KEY,
                                     lambda v: _scale_arg(v.replace(" ", ",")))
    _check_size(map_path, pixels.shape[:2], scheme, boundary)
    nm = _decode(map_path, pixels, info, args, _read_mask(args.mask, map_path, pixels.shape[:2]))
    encoding = f"{nm.bits}-bit codes" if nm.bits else f"{nm.dtype} {nm.value_range}"
    echo(f"read {map_path}: {_size(pixels)} {pixels.dtype}, {encoding}, layout {nm.layout}")
    for note in nm.notes:
        echo(f"  {_in_flags(note)}")
    if not nm.plausible:
        raise _not_a_normal_map(map_path, nm, args)
    conv, conv_from = _convention(map_path, nm, args, scheme, boundary, scale, echo)
    disc = conv.discretization(scheme, boundary, scale)
    echo(f"  convention {conv} ({conv_from}); {_describe_disc(disc)} (scheme {scheme_from}, "
         f"boundary {boundary_from}, scale {scale_from})")
    normals, valid = nm.arranged(conv)
    result, converged = _solve(map_path, normals, valid, disc, args, nm.bits, echo)
    height = _heights_to_write(result, output, args.normalize, echo)
    written = io.write_height(output, height, bits=args.bits, overwrite=args.overwrite)
    if written.offset is not None:
        echo(f"wrote {written.path}: {args.bits}-bit PNG, height = offset + scale * code with "
             f"offset {written.offset!r}, scale {written.scale!r} (recorded in the file)")
    else:
        echo(f"wrote {written.path}: {written.source}")
    return {"convention": conv, "method": result.method, "converged": converged,
            "gradient_residual": float(np.max(np.asarray(result.gradient_residual)))}


def _height(args) -> int:
    _reconstruct_file(args.map, args.output, args)
    return 0


# --------------------------------------------------------------------------------------------
# info


def _info_height(path, pixels) -> int:
    """Describe a height image; non-finite pixels are counted, not an error."""
    from . import io

    values = pixels[..., 0]
    if values.dtype.kind == "f" and np.isinf(values).any():
        heights = values.astype(np.float64)
        source = f"{pixels.shape[2]}-channel {pixels.dtype}: heights as stored"
    else:
        read = io.read_height(path)
        heights, source = read.height, read.source
    _echo(f"kind: height image; {source}")
    finite = np.isfinite(heights)
    if finite.any():
        _echo(f"heights: {heights[finite].min():.6g} .. {heights[finite].max():.6g}")
    if not finite.all():
        unknown = int(np.count_nonzero(np.isnan(heights)))
        infinite = int(np.count_nonzero(np.isinf(heights)))
        _echo(f"invalid pixels: {unknown + infinite} of {heights.size} ({unknown} unknown (NaN), "
              f"{infinite} infinite: replace those before `heightrecon normals`)")
    return 0


def _info_not_normal(path, args) -> int:
    from . import io

    try:
        source = f"; as a height image: {io.read_height(path).source}"
    except ValueError:
        source = ""
    hint = "" if args.mask != "none" else "; if only a background is not, pass --mask"
    _echo(f"kind: not a normal map (the pixels are not unit vectors with z > 0{hint}){source}")
    return 0


def _info_convention(path, nm, md, args):
    """Print the detected and recorded conventions; return the one that arranges the map."""
    from . import io
    from .conventions import PRESETS, as_convention, detect_convention

    scheme = args.scheme or md.get(io.SCHEME_KEY, _DEFAULTS["scheme"])
    boundary = args.boundary or md.get(io.BOUNDARY_KEY, _DEFAULTS["boundary"])
    conv = PRESETS["opengl"]
    need = _min_samples(scheme) if scheme in _SCHEMES else None
    if need is not None and min(nm.shape) < need:
        _echo(f"detected convention: none: detection with {scheme} differences needs a map of at "
              f"least {need} x {need} pixels (this one is {nm.shape[1]} x {nm.shape[0]}): the "
              "handedness and the y axis show only in how x and y slopes agree")
    else:
        with _about(path):
            found = detect_convention(nm.normals, scheme=scheme, boundary=boundary, valid=nm.valid)
        _echo(f"detected convention ({scheme}, {boundary}): {found.describe()}")
        conv = found.convention
    if io.CONVENTION_KEY in md:
        with _about(path):
            conv = as_convention(md[io.CONVENTION_KEY])
        _echo(f"recorded convention: {conv}")
    return conv


def _info(args) -> int:
    from . import io

    path = Path(args.file)
    pixels, info = io.read_pixels(path)
    channels = ", ".join(info.get("channels", ())) or "?"
    _echo(f"file: {path}")
    _echo(f"size: {_size(pixels)} ({channels}), {pixels.dtype}")
    md = _metadata(info)
    chunks = info.get("png:colour_chunks")
    if chunks is not None:
        _echo(f"colour tags: {', '.join(chunks) if chunks else 'none'}")
    if pixels.shape[2] == 1 or io.OFFSET_KEY in md:
        return _info_height(path, pixels)
    nm = _decode(path, pixels, info, args, _read_mask(args.mask, path, pixels.shape[:2]))
    if not nm.plausible:
        return _info_not_normal(path, args)
    encoding = f"{nm.bits}-bit codes" if nm.bits else f"{nm.dtype}, range {nm.value_range}"
    _echo(f"kind: normal map, {encoding}, layout {nm.layout}")
    for note in nm.notes:
        _echo(f"  {_in_flags(note)}")
    if nm.srgb == "looks":
        _echo("  looks sRGB-encoded (neutral ≈ 188): re-export as linear data")
    conv = _info_convention(path, nm, md, args)
    for key in (io.SCHEME_KEY, io.BOUNDARY_KEY, io.SIGMA_KEY, io.ROUNDING_KEY):
        if key in md:
            _echo(f"recorded {key.split(':')[1]}: {md[key]}")
    _, valid = nm.arranged(conv)
    invalid = int(np.count_nonzero(~valid))
    _echo(f"invalid pixels: {invalid} of {valid.size} ({100 * invalid / valid.size:.2f} %)")
    return 0


# --------------------------------------------------------------------------------------------
# batch


class _Progress:
    """A one-line progress bar on a terminal; one line per step elsewhere (logs, pipes)."""

    def __init__(self, total: int, stream=None, width: int = 28):
        self.total, self.width = total, width
        self.stream = stream or sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()

    def show(self, done: int, label: str) -> None:
        filled = self.width * done // max(self.total, 1)
        bar = "#" * filled + "-" * (self.width - filled)
        text = f"[{bar}] {done}/{self.total} {label}"
        if self.tty:
            self.stream.write("\r\033[K" + text)
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def clear(self) -> None:
        if self.tty:
            self.stream.write("\r\033[K")
            self.stream.flush()


def _output_folder(out: Path, flag: str) -> Path:
    """Create the output folder of `flag` (and those above it) if missing; raise if it cannot be."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out}: is a file, not a folder; choose another {flag}.")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise ValueError(f"{out}: cannot create the output folder ({error.strerror or error}); "
                         f"choose another {flag}.") from None
    return out


def _batch(args) -> int:
    from .io import SUFFIXES

    folder, out = Path(args.in_dir), Path(args.output)
    if not folder.is_dir():
        raise ValueError(f"{folder}: not a folder; pass the folder that holds the normal maps.")
    maps = sorted(p for p in folder.iterdir()
                  if p.is_file() and p.suffix.lower() in SUFFIXES and not p.name.startswith("."))
    if not maps:
        raise ValueError(f"{folder}: no normal maps ({', '.join(SUFFIXES)}) in this folder.")
    _output_folder(out, "-o")
    suffix = "." + args.format
    progress = _Progress(len(maps))
    failed = []
    written = 0
    for k, path in enumerate(maps):
        progress.show(k, path.name)
        target = out / f"{path.stem}_height{suffix}"
        lines = []
        try:
            summary = _reconstruct_file(path, target, args, inputs=maps, echo=lines.append)
        except BrokenPipeError:
            raise
        except (ValueError, OSError) as error:
            progress.clear()
            failed.append((path.name, str(error)))
            print(f"heightrecon: error: {_in_flags(str(error))}", file=sys.stderr, flush=True)
            continue
        progress.clear()
        written += 1
        _echo(f"{path.name} -> {target}: convention {summary['convention']}, method "
              f"{summary['method']}, gradient RMS {summary['gradient_residual']:.3g}"
              + ("" if summary["converged"] else ", NOT converged"))
        if args.verbose:
            for line in lines:
                _echo("  " + line)
    progress.show(len(maps), "done")
    progress.clear()
    _echo(f"batch: {written} of {len(maps)} map(s) written to {out}"
          + (f"; {len(failed)} failed: {', '.join(name for name, _ in failed)}" if failed else ""))
    return EXIT_SOME_FAILED if failed else 0


# --------------------------------------------------------------------------------------------
# demo


def _demo(args) -> int:
    from ._demo import run_demo

    run_demo(_output_folder(Path(args.out), "--out"), size=args.size, overwrite=args.overwrite)
    return 0


# --------------------------------------------------------------------------------------------
# Parser


def _add_discretization(parser, *, defaults: bool) -> None:
    hint = "" if defaults else " (default: recorded in the file, else %s)"
    parser.add_argument("--scheme", choices=_SCHEMES, default=_DEFAULTS["scheme"] if defaults else None,
                        help="finite differences: one-sided (Eq 3) or centred (Eq 5)"
                        + (" (default: %(default)s)" if defaults else hint % "centred"))
    parser.add_argument("--boundary", choices=_BOUNDARIES,
                        default=_DEFAULTS["boundary"] if defaults else None,
                        help="boundary rule: wrap (Eq 8/11), extrapolate (Eq 7/10), duplicate (Eq 9), free"
                        + (" (default: %(default)s)" if defaults else hint % "wrap"))
    parser.add_argument("--scale", type=_scale_arg, default=_DEFAULTS["scale"] if defaults else None,
                        metavar="S[,SY]",
                        help="the scales σx, σy multiplying the differences (Eq 4, 6); the seed's "
                        "example uses 4" + (" (default: 1)" if defaults else hint % "1"))


def _add_reading(parser) -> None:
    parser.add_argument("--layout", choices=("auto", "rgb", "rg", "ag"), default="auto",
                        help="channels: rgb, rg (x, y as in BC5) or ag (x in alpha, y in green as in "
                        "DXT5nm); z is rebuilt for two-channel maps (default: %(default)s)")
    parser.add_argument("--range", choices=("auto", "unit", "signed"), default="auto",
                        help="float maps: unit (colour 0..1) or signed (raw -1..1) (default: %(default)s)")
    parser.add_argument("--mask", default="none", metavar="none|alpha|FILE",
                        help="pixels that belong to the map: alpha (opaque pixels) or an image whose "
                        "nonzero pixels (first channel) are inside; the background outside is left "
                        "out of every decision and of the reconstruction (default: %(default)s)")


def _add_height_options(parser) -> None:
    _add_reading(parser)
    parser.add_argument("--rounding", choices=("truncate", "round"), default=None,
                        help="how the maker quantized 8/16-bit maps: truncate (the seed's) or round "
                        "(glTF, Blender, Unity) (default: recorded in the file, else truncate)")
    parser.add_argument("--convention", type=_convention_or_auto, default="auto",
                        metavar="NAME|SPEC|auto",
                        help="opengl, directx, seed, a spec such as y-x+z+, or auto: recorded in the "
                        "file, else detected from the map (default: %(default)s)")
    parser.add_argument("--prior", choices=("x+", "x-"), default="x+",
                        help="for auto: flipping both x and y gives the map of -h, which no data can "
                        "tell apart; x+ picks opengl/directx, x- the seed's left-handed reading "
                        "(default: %(default)s)")
    _add_discretization(parser, defaults=False)
    parser.add_argument("--method", choices=_METHODS, default="auto",
                        help="reconstruction method (default: %(default)s)")
    parser.add_argument("--normalize", action="store_true",
                        help="rescale the heights to 0..1 before writing")
    parser.add_argument("--bits", type=int, choices=(8, 16), default=16,
                        help="bits of a PNG height image (default: %(default)s)")
    parser.add_argument("--overwrite", action="store_true", help="replace existing output files")


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    debug = argparse.ArgumentParser(add_help=False)
    debug.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                       help="show Python tracebacks on errors")
    parser = _Parser(
        prog="heightrecon",
        description="Reconstruct height fields from normal maps with the discretization that made them.",
    )
    parser.add_argument("--debug", action="store_true", help="show Python tracebacks on errors")
    parser.add_argument("--version", action="version", version=f"heightrecon {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    normals = sub.add_parser(
        "normals", parents=[debug], help="height image -> normal map",
        description="Make a normal map from a height image (one channel; a colour image is turned "
        "into its intensity, as in the seed's example). Heights of 16-bit PNGs written by "
        "heightrecon are read with their recorded offset and scale.")
    normals.add_argument("height", help="height image (.png, .tif, .exr, .npy)")
    normals.add_argument("-o", "--output", required=True, help="normal map to write (.png, .tif, .exr, .npy)")
    _add_discretization(normals, defaults=True)
    normals.add_argument("--convention", type=_convention_arg, default="opengl", metavar="NAME|SPEC",
                         help="opengl, directx, seed or a spec such as y-x+z+ (default: %(default)s)")
    normals.add_argument("--bits", type=int, choices=(8, 16), default=8,
                         help="bits per channel of PNG/TIFF maps (default: %(default)s)")
    normals.add_argument("--rounding", choices=("truncate", "round"), default="truncate",
                         help="quantization: truncate (the seed's) or round (glTF, Blender, Unity) "
                         "(default: %(default)s)")
    normals.add_argument("--range", choices=("unit", "signed"), default="unit",
                         help="EXR maps: colour 0..1 or raw -1..1 (default: %(default)s)")
    normals.add_argument("--overwrite", action="store_true", help="replace an existing output file")
    normals.set_defaults(run=_normals)

    height = sub.add_parser(
        "height", parents=[debug], help="normal map -> height image",
        description="Reconstruct the height field of a normal map and write it as a 16-bit PNG "
        "(offset and scale recorded), float EXR/TIFF or .npy. Prints what was detected, the "
        "solver status and the residuals.")
    height.add_argument("map", help="normal map (.png, .tif, .exr, .npy)")
    height.add_argument("-o", "--output", required=True, help="height image to write")
    _add_height_options(height)
    height.set_defaults(run=_height)

    info = sub.add_parser(
        "info", parents=[debug], help="describe an image file",
        description="Size, channels, type, encoding guess, detected convention and fraction of "
        "invalid pixels of a normal map; range and scaling of a height image.")
    info.add_argument("file", help="image (.png, .tif, .exr, .npy)")
    _add_reading(info)
    info.add_argument("--scheme", choices=_SCHEMES, default=None,
                      help="scheme assumed by the detection (default: recorded in the file, else centred)")
    info.add_argument("--boundary", choices=_BOUNDARIES, default=None,
                      help="boundary assumed by the detection (default: recorded in the file, else wrap)")
    info.set_defaults(run=_info)

    batch = sub.add_parser(
        "batch", parents=[debug], help="every normal map in a folder -> height images",
        description="Reconstruct every normal map in IN_DIR into OUT_DIR/<name>_height.<format> "
        "(OUT_DIR is created if missing). A bad file is reported and skipped; the exit status is 1 "
        "if any failed.")
    batch.add_argument("in_dir", metavar="IN_DIR", help="folder of normal maps")
    batch.add_argument("-o", "--output", required=True, metavar="OUT_DIR", help="folder for the heights")
    batch.add_argument("--format", choices=("png", "exr", "tif", "npy"), default="png",
                       help="height file format (default: %(default)s)")
    batch.add_argument("-v", "--verbose", action="store_true", help="print the full report of each map")
    _add_height_options(batch)
    batch.set_defaults(run=_batch)

    demo = sub.add_parser(
        "demo", parents=[debug], help="run the main job on built-in procedural bricks",
        description="Make an 8-bit normal map of procedural bricks the seed's way, reconstruct it, "
        "print the errors and write the normal map (with its settings recorded) and 16-bit height "
        "PNGs.")
    demo.add_argument("--out", default="heightrecon-demo", help="output folder (default: %(default)s)")
    demo.add_argument("--size", type=_size_arg, default=256,
                      help="image size in pixels, at least 3 (default: %(default)s)")
    demo.add_argument("--overwrite", action="store_true", help="replace existing output files")
    demo.set_defaults(run=_demo)
    return parser


# --------------------------------------------------------------------------------------------
# Running


def _show_warning(message, category, filename, lineno, file=None, line=None):
    print(f"heightrecon: warning: {_in_flags(str(message))}", file=sys.stderr, flush=True)


def _fail(error) -> int:
    print(f"heightrecon: error: {_in_flags(str(error))}", file=sys.stderr, flush=True)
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


def _run(argv) -> int:
    try:
        args = build_parser().parse_args(argv)
    except _UsageError as error:
        return _fail(error)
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
        print(f"heightrecon: error: internal error ({type(error).__name__}: {error}); please "
              "report it with the output of --debug.", file=sys.stderr, flush=True)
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
