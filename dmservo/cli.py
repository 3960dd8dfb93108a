"""The ``dmservo`` command line: one subcommand per job, errors as one line and a non-zero exit."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _cmd_build(args: argparse.Namespace) -> int:
    from .build import build_all

    for path in build_all(Path(args.out_dir), stock_binary=args.stock_binary, only=args.fmu or None):
        print(path)
    return 0


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="dmservo", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("build", help="build every FMU of the project into OUT_DIR/fmus")
    p.add_argument("--out-dir", default="build", help="build folder (default: build)")
    p.add_argument("--fmu", action="append", help="build only this FMU (model identifier); repeatable")
    p.add_argument(
        "--stock-binary",
        action="store_true",
        help="keep pythonfmu's own binary instead of the project's FMI wrapper (errors become fmi2Fatal)",
    )
    p.set_defaults(func=_cmd_build)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = make_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, RuntimeError, OSError) as exc:
        print(f"dmservo {args.command}: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
