"""Latency of one replanning step (one action chunk, batch 1): PyTorch eager vs the exported ONNX graph.

    .venv/bin/python benchmarks/bench_export.py [--presets act fewt] [--scales cpu full] [--threads 2]

Rows: PyTorch fp32 eager (``policy.predict_action_chunk``), PyTorch bf16 autocast, and onnxruntime
(CPU execution provider, graph optimisations on) on the file ``fewt export`` writes. Every variant
gets the same observation; the ONNX column also reports its largest difference from PyTorch fp32.
Random-init weights (latency does not depend on them).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import torch
from _common import machine, median_ms, table


def measure(preset: str, scale: str, threads: int, repeats: int) -> list[str]:
    """One row: fp32 and bf16 eager, onnxruntime, the ONNX difference and the file size."""
    import onnxruntime as ort

    from fewt_policy import make_policy
    from fewt_policy.export import check_onnx, example_inputs, export_onnx, input_names

    policy = make_policy(preset, scale, load_pretrained=False).eval()  # random weights: latency and parity only
    cfg = policy.config
    obs = dict(zip(input_names(policy), example_inputs(policy, batch=1)))
    fp32 = median_ms(lambda: policy.predict_action_chunk(obs), repeats)

    def bf16():
        with torch.autocast("cpu", dtype=torch.bfloat16):
            return policy.predict_action_chunk(obs)

    bf = median_ms(bf16, repeats)
    with tempfile.TemporaryDirectory() as tmp:
        path = export_onnx(policy, Path(tmp) / "p.onnx")
        diff = check_onnx(policy, path, samples=1)
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        sess = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        feed = {k: v.numpy() for k, v in obs.items()}
        onnx_ms = median_ms(lambda: sess.run(None, feed), repeats)
        mb = path.stat().st_size / 1e6
    return [scale, preset, f"{cfg.image_size[0]}x{cfg.image_size[1]}", f"{fp32:.1f}", f"{bf:.1f}", f"{onnx_ms:.1f}",
            f"{fp32 / onnx_ms:.2f}x", f"{diff:.1e}", f"{mb:.1f}"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presets", nargs="+", default=["act", "fewt"])
    ap.add_argument("--scales", nargs="+", default=["cpu", "full"])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=10)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    rows = []
    for scale in args.scales:
        for preset in args.presets:
            rows.append(measure(preset, scale, args.threads, args.repeats))
            print(rows[-1], flush=True)
    print(machine())
    print(table(["scale", "preset", "image", "torch fp32 ms", "torch bf16 ms", "onnxruntime ms", "ort speed-up",
                 "max abs diff", "file MB"], rows))


if __name__ == "__main__":
    main()
