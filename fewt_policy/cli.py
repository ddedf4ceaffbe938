"""The ``fewt`` command line: thin wrappers over library functions.

Subcommands:
    blocks  Parameters, FLOPs and CPU latency of each freqattn block inside a timm ResNet18.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence

__all__ = ["main", "parse_size"]


def parse_size(text: str) -> tuple[int, int]:
    """Parse ``"HxW"`` (e.g. ``"480x640"``) into ``(H, W)``."""
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"expected HxW such as 480x640; got {text!r}") from err
    if h <= 0 or w <= 0:
        raise argparse.ArgumentTypeError(f"image size must be positive; got {text!r}")
    return h, w


def init_logging(verbose: bool = False) -> None:
    """Configure logging once, for the command line."""
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO, format="%(levelname)s %(name)s: %(message)s")


def _cmd_blocks(args: argparse.Namespace) -> int:
    import torch

    from freqattn.analysis.report import block_report, format_table

    if args.threads:
        torch.set_num_threads(args.threads)
    rows = block_report(args.image_size, batch_size=args.batch_size, repeats=args.repeats)
    print(format_table(rows, args.image_size, args.batch_size))
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``fewt``."""
    parser = argparse.ArgumentParser(prog="fewt", description="FEWT / freqattn command line")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("blocks", help="params, FLOPs and CPU latency of each block inside a timm ResNet18")
    p.add_argument("--image-size", type=parse_size, default=(120, 160), help="HxW (default 120x160)")
    p.add_argument("--batch-size", type=int, default=1)
    p.add_argument("--repeats", type=int, default=5, help="timed repetitions per measurement")
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: torch default)")
    p.set_defaults(func=_cmd_blocks)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``fewt`` console script."""
    args = build_parser().parse_args(argv)
    init_logging(args.verbose)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
