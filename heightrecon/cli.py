"""The `heightrecon` command line."""

from __future__ import annotations

import argparse
import sys
import traceback


def _demo(args) -> int:
    from ._demo import run_demo

    run_demo(args.out, size=args.size, overwrite=args.overwrite)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="heightrecon",
        description="Reconstruct height fields from normal maps with the discretization that made them.",
    )
    parser.add_argument("--debug", action="store_true", help="show Python tracebacks on errors")
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="run the main job on built-in procedural bricks",
                          description="Make an 8-bit normal map of procedural bricks the seed's way, "
                          "reconstruct it, print the errors and write PNG files.")
    demo.add_argument("--out", default="heightrecon-demo", help="output folder (default: %(default)s)")
    demo.add_argument("--size", type=int, default=256, help="image size in pixels (default: %(default)s)")
    demo.add_argument("--overwrite", action="store_true", help="replace existing output files")
    demo.set_defaults(run=_demo)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.run(args)
    except (ValueError, OSError) as error:
        if args.debug:
            traceback.print_exc()
        print(f"heightrecon: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("heightrecon: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
