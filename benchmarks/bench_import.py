"""Import time: ``import freqattn`` (and the policy package) against ``import torch`` alone.

Each row is the median over fresh interpreters (``python -c "import ..."``), so nothing is cached in
the process; the floor is ``import torch``, which every row pays. Goal: ``import freqattn`` within
0.3 s of ``import torch``.

    .venv/bin/python benchmarks/bench_import.py [--repeats 7]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys

from _common import machine, table

ROWS = {
    "import torch (the floor)": "import torch",
    "import freqattn": "import torch, freqattn",
    "from freqattn import FEEMA; FEEMA(512)": "import torch; from freqattn import FEEMA; FEEMA(512)",
    "import fewt_policy": "import torch, fewt_policy",
}


def seconds(code: str) -> tuple[float, bool]:
    """Wall time of the imports in a fresh interpreter, and whether torch._dynamo got imported."""
    probe = (f"import time; t = time.perf_counter(); {code}; dt = time.perf_counter() - t; import sys; "
             "print(dt, 'torch._dynamo' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True).stdout.split()
    return float(out[-2]), out[-1] == "True"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7, help="fresh interpreters per row")
    args = parser.parse_args()
    results = {}
    for name, code in ROWS.items():
        runs = [seconds(code) for _ in range(args.repeats)]
        results[name] = (statistics.median(t for t, _ in runs), any(d for _, d in runs))
    floor = results["import torch (the floor)"][0]
    print(machine())
    print(table(["what", "median s", "over import torch (s)", "imports torch._dynamo"],
                [[name, f"{t:.2f}", f"{t - floor:+.2f}", "yes" if d else "no"] for name, (t, d) in results.items()]))


if __name__ == "__main__":
    main()
