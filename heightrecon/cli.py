"""The `heightrecon` command line: normals, height, info, batch and demo.

Every user error ends with one line ``heightrecon: error: ...`` on stderr and exit status 2
(``--debug`` shows the traceback); `batch` exits with 1 if some files failed.
"""

from __future__ import annotations

import argparse
import sys
import traceback
import warnings
from pathlib import Path

import numpy as np

EXIT_USER_ERROR = 2
EXIT_SOME_FAILED = 1

_SCHEMES = ("one-sided", "centred")
_BOUNDARIES = ("wrap", "extrapolate", "duplicate", "free")
_METHODS = ("auto", "telescoping", "fft", "dct", "cg")
_DEFAULTS = {"scheme": "centred", "boundary": "wrap", "scale": (1.0, 1.0)}


def _echo(*parts) -> None:
    print(*parts, flush=True)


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
# normals


def _normals(args) -> int:
    from ._forward import normals_from_height
    from .conventions import as_convention
    from .io import read_height, write_normal_map

    heights = read_height(args.height)
    _echo(f"read {args.height}: {heights.height.shape[1]} x {heights.height.shape[0]}, {heights.source}")
    conv = as_convention(args.convention)
    disc = conv.discretization(args.scheme, args.boundary, args.scale)
    normals = np.asarray(normals_from_height(heights.height, disc))
    _echo(f"normal map: {_describe_disc(disc)}, convention {conv}")
    path = write_normal_map(args.output, normals, bits=args.bits, rounding=args.rounding,
                            convention=conv, value_range=args.range, disc=disc,
                            overwrite=args.overwrite)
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


def _setting(args, name, metadata, key, parse=str):
    """A discretization setting: given on the command line, recorded in the file, or the default."""
    value = getattr(args, name)
    if value is not None:
        return value, "given"
    if key in metadata:
        try:
            recorded = parse(metadata[key])
        except (ValueError, argparse.ArgumentTypeError):
            raise ValueError(f"the file's {key} metadata {metadata[key]!r} is damaged; pass --{name}.") from None
        return recorded, "recorded in the file"
    return _DEFAULTS[name], "default"


def _read_mask(spec: str, shape) -> np.ndarray:
    from .io import read_image

    pixels = read_image(spec)
    if pixels.shape[:2] != tuple(shape):
        raise ValueError(f"{spec}: the mask is {pixels.shape[1]} x {pixels.shape[0]} but the map is "
                         f"{shape[1]} x {shape[0]}.")
    return pixels[..., 0] > 0


def _reconstruct_file(map_path, output, args, echo=_echo) -> dict:
    """Read one normal map, pick its convention, reconstruct and write the heights."""
    from . import io
    from ._reconstruct import reconstruct
    from .conventions import as_convention, detect_convention

    alpha = "mask" if args.mask == "alpha" else "ignore"
    pixels, info = io.read_pixels(map_path)
    nm = io.normal_map_from_pixels(pixels, layout=args.layout, value_range=args.range,
                                   rounding=args.rounding, alpha=alpha, info=info, path=map_path)
    encoding = f"{nm.bits}-bit codes" if nm.bits else f"{nm.dtype} {nm.value_range}"
    echo(f"read {map_path}: {_size(pixels)} {pixels.dtype}, {encoding}, layout {nm.layout}")
    for note in nm.notes:
        echo(f"  {note}")
    if not nm.plausible:
        raise ValueError(f"{map_path}: the pixels do not decode to unit normals with z > 0; check "
                         "--layout and --range (is this a normal map?).")
    md = nm.metadata
    scheme, scheme_from = _setting(args, "scheme", md, io.SCHEME_KEY)
    boundary, boundary_from = _setting(args, "boundary", md, io.BOUNDARY_KEY)
    scale, scale_from = _setting(args, "scale", md, io.SIGMA_KEY, lambda v: _scale_arg(v.replace(" ", ",")))
    if args.convention != "auto":
        conv, conv_from = as_convention(args.convention), "given"
    elif io.CONVENTION_KEY in md:
        conv, conv_from = as_convention(md[io.CONVENTION_KEY]), "recorded in the file"
    else:
        found = detect_convention(nm.normals, scheme=scheme, boundary=boundary, scale=scale,
                                  valid=nm.valid, x_sign=1 if args.prior == "x+" else -1)
        conv, conv_from = found.convention, "detected"
        echo(f"  detected convention: {found.describe()}")
        if not np.isfinite(found.curl) or found.confidence < 0.5:
            warnings.warn(f"{map_path}: the convention cannot be told from this map (confidence "
                          f"{found.confidence:.2f}); pass --convention.", UserWarning, stacklevel=2)
    disc = conv.discretization(scheme, boundary, scale)
    echo(f"  convention {conv} ({conv_from}); {_describe_disc(disc)} (scheme {scheme_from}, "
         f"boundary {boundary_from}, scale {scale_from})")

    normals, valid = nm.arranged(conv)
    if args.mask not in ("none", "alpha"):
        valid &= _read_mask(args.mask, nm.shape)
    invalid = int(np.count_nonzero(~valid))
    if invalid:
        echo(f"  {invalid} of {valid.size} pixels unusable (masked, transparent, z <= 0 or not finite): "
             "reconstructing with a mask")
    result = reconstruct(normals, disc, method=args.method, mask=None if not invalid else valid,
                         bits=nm.bits)
    height = np.asarray(result.height, np.float64)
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
    unknown = np.isnan(height)
    if args.normalize and not unknown.all():
        lo, hi = float(np.nanmin(height)), float(np.nanmax(height))
        height = (height - lo) / (hi - lo) if hi > lo else np.where(unknown, np.nan, 0.0)
    if unknown.any() and Path(output).suffix.lower() == ".png":
        fill = float(np.nanmin(height)) if not unknown.all() else 0.0
        height = np.where(unknown, fill, height)
        echo(f"  {int(np.count_nonzero(unknown))} pixel(s) of unknown height written as the lowest "
             "height (a PNG has no NaN; .exr, .tif and .npy keep NaN)")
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


def _info(args) -> int:
    from . import io
    from .conventions import as_convention, detect_convention

    path = Path(args.file)
    pixels, info = io.read_pixels(path)
    channels = ", ".join(info.get("channels", ())) or "?"
    _echo(f"file: {path}")
    _echo(f"size: {_size(pixels)} ({channels}), {pixels.dtype}")
    md = {k: v for k, v in info.items() if str(k).startswith("heightrecon:")}
    chunks = info.get("png:colour_chunks")
    if chunks is not None:
        _echo(f"colour tags: {', '.join(chunks) if chunks else 'none'}")
    if pixels.shape[2] == 1 or io.OFFSET_KEY in md:
        heights = io.read_height(path)
        _echo(f"kind: height image; {heights.source}")
        _echo(f"heights: {heights.height.min():.6g} .. {heights.height.max():.6g}")
        return 0
    nm = io.normal_map_from_pixels(pixels, layout=args.layout, value_range=args.range, info=info,
                                   path=path)
    if not nm.plausible:
        _echo("kind: not a normal map (the pixels are not unit vectors with z > 0); as a height "
              f"image: {io.read_height(path).source}")
        return 0
    encoding = f"{nm.bits}-bit codes" if nm.bits else f"{nm.dtype}, range {nm.value_range}"
    _echo(f"kind: normal map, {encoding}, layout {nm.layout}")
    for note in nm.notes:
        _echo(f"  {note}")
    if nm.srgb == "looks":
        _echo("  looks sRGB-encoded (neutral ≈ 188): re-export as linear data")
    scheme = args.scheme or md.get(io.SCHEME_KEY, _DEFAULTS["scheme"])
    boundary = args.boundary or md.get(io.BOUNDARY_KEY, _DEFAULTS["boundary"])
    found = detect_convention(nm.normals, scheme=scheme, boundary=boundary, valid=nm.valid)
    _echo(f"detected convention ({scheme}, {boundary}): {found.describe()}")
    conv = found.convention
    if io.CONVENTION_KEY in md:
        conv = as_convention(md[io.CONVENTION_KEY])
        _echo(f"recorded convention: {conv}")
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


def _batch(args) -> int:
    from .io import SUFFIXES

    folder, out = Path(args.in_dir), Path(args.output)
    if not folder.is_dir():
        raise ValueError(f"{folder}: not a folder.")
    maps = sorted(p for p in folder.iterdir()
                  if p.is_file() and p.suffix.lower() in SUFFIXES and not p.name.startswith("."))
    if not maps:
        raise ValueError(f"{folder}: no normal maps ({', '.join(SUFFIXES)}) in this folder.")
    suffix = "." + args.format
    progress = _Progress(len(maps))
    failed = []
    written = 0
    for k, path in enumerate(maps):
        progress.show(k, path.name)
        target = out / f"{path.stem}_height{suffix}"
        lines = []
        try:
            summary = _reconstruct_file(path, target, args, echo=lines.append)
        except (ValueError, OSError) as error:
            progress.clear()
            failed.append((path.name, str(error)))
            print(f"heightrecon: error: {error}", file=sys.stderr, flush=True)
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

    run_demo(args.out, size=args.size, overwrite=args.overwrite)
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


def _add_height_options(parser) -> None:
    _add_reading(parser)
    parser.add_argument("--rounding", choices=("truncate", "round"), default=None,
                        help="how the maker quantized 8/16-bit maps: truncate (the seed's) or round "
                        "(glTF, Blender, Unity) (default: recorded in the file, else truncate)")
    parser.add_argument("--convention", default="auto", metavar="NAME|SPEC|auto",
                        help="opengl, directx, seed, a spec such as y-x+z+, or auto: recorded in the "
                        "file, else detected from the map (default: %(default)s)")
    parser.add_argument("--prior", choices=("x+", "x-"), default="x+",
                        help="for auto: flipping both x and y gives the map of -h, which no data can "
                        "tell apart; x+ picks opengl/directx, x- the seed's left-handed reading "
                        "(default: %(default)s)")
    _add_discretization(parser, defaults=False)
    parser.add_argument("--method", choices=_METHODS, default="auto",
                        help="reconstruction method (default: %(default)s)")
    parser.add_argument("--mask", default="none", metavar="none|alpha|FILE",
                        help="pixels to leave out besides unusable ones: alpha (transparent pixels) "
                        "or an image whose zero pixels are outside (default: %(default)s)")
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
    parser = argparse.ArgumentParser(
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
    normals.add_argument("--convention", default="opengl", metavar="NAME|SPEC",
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
        description="Reconstruct every normal map in IN_DIR into OUT_DIR/<name>_height.<format>. "
        "A bad file is reported and skipped; the exit status is 1 if any failed.")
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
        "print the errors and write the normal map and 16-bit height PNGs.")
    demo.add_argument("--out", default="heightrecon-demo", help="output folder (default: %(default)s)")
    demo.add_argument("--size", type=int, default=256, help="image size in pixels (default: %(default)s)")
    demo.add_argument("--overwrite", action="store_true", help="replace existing output files")
    demo.set_defaults(run=_demo)
    return parser


def _show_warning(message, category, filename, lineno, file=None, line=None):
    print(f"heightrecon: warning: {message}", file=sys.stderr, flush=True)


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    debug = getattr(args, "debug", False)
    try:
        with warnings.catch_warnings():
            warnings.showwarning = _show_warning
            warnings.simplefilter("always", UserWarning)  # every map's warning, not only the first
            return args.run(args)
    except (ValueError, OSError) as error:
        if debug:
            traceback.print_exc()
        print(f"heightrecon: error: {error}", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        print("heightrecon: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
