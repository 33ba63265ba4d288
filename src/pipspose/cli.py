"""The ``pipspose`` command.

Each command group lives in :mod:`pipspose.commands` and exposes
``add_parser(subparsers)``, which registers its sub-commands and sets ``func`` on the
parsed namespace. User errors (:class:`pipspose.errors.PipsposeError`) print one line and
exit with status 2; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from collections.abc import Sequence

from pipspose import __version__
from pipspose.errors import PipsposeError
from pipspose.utils.threads import command_threads


def build_parser() -> argparse.ArgumentParser:
    """Build the top-level parser with every command group registered."""
    from pipspose.commands import COMMAND_GROUPS

    parser = argparse.ArgumentParser(
        prog="pipspose",
        description="6D pose, size and uncertainty with positive-incentive point sampling.",
    )
    parser.add_argument("--version", action="version", version=f"pipspose {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    parser.add_argument(
        "--threads",
        dest="torch_threads",
        type=int,
        default=None,
        metavar="N",
        help="CPU threads of torch and OpenMP (default: 1, or OMP_NUM_THREADS when you set "
        "it; one thread keeps the small presets fast on a CPU shared with other jobs, "
        "see docs/performance.md)",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for add_parser in COMMAND_GROUPS:
        add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the process exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(levelname)s %(name)s: %(message)s",
    )
    try:
        with command_threads(args.torch_threads):
            rc = args.func(args)
    except PipsposeError as err:
        print(f"pipspose {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"pipspose {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the output was piped into a reader that stopped (head)
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    return int(rc or 0)


if __name__ == "__main__":
    raise SystemExit(main())
