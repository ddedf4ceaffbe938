"""Parameters, FLOPs (fvcore with elementwise handles) and CPU latency of each block in ResNet18.

Every variant is a randomly initialised timm ResNet18 feature extractor; rows differ only in the
block and where it sits (after ``layer4`` as ACT+EMA, in every residual block as timm's
``attn_layer``, or as the downsampling layer). Usage::

    .venv/bin/python benchmarks/bench_blocks.py [--sizes 120x160 480x640] [--repeats 5] [--rounds 3]
"""

from __future__ import annotations

import argparse
import warnings

import torch
from _common import machine

from fewt_policy.cli import parse_size
from freqattn.analysis.report import block_report, format_table


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=parse_size, nargs="+", default=[(120, 160), (480, 640)])
    parser.add_argument("--batch-size", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--rounds", type=int, default=3, help="interleaved passes over the variants")
    parser.add_argument("--threads", type=int, default=0)
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    warnings.filterwarnings("ignore")
    print(machine())
    for size in args.sizes:
        rows = block_report(size, batch_size=args.batch_size, repeats=args.repeats, progress=False,
                            rounds=args.rounds)
        print()
        print(format_table(rows, size, args.batch_size))


if __name__ == "__main__":
    main()
