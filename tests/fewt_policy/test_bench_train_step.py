"""``benchmarks/bench_train_step.py --profile``: the convolutions read off a torch profile."""

import sys
from pathlib import Path

import pytest
import torch
from torch import nn

ROOT = Path(__file__).resolve().parents[2]


def _bench():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import bench_train_step

    return bench_train_step


def test_conv_rows_count_each_convolution_and_its_arithmetic_as_fvcore_does():
    """Two convolutions of which fvcore counts the multiply-adds (a strided 7x7 one, whose output is smaller
    than its input, and a grouped 3x3 one run twice): one row each, with its calls, both directions timed,
    and 2 flops per multiply-add; a 1x1 convolution that only runs forward has no output size, so no rate."""
    from fvcore.nn import FlopCountAnalysis
    from torch.profiler import ProfilerActivity, profile

    stem = nn.Conv2d(3, 16, 7, stride=2, padding=3)
    grouped = nn.Conv2d(16, 32, 3, padding=1, groups=4)
    head = nn.Conv2d(32, 8, 1)

    def forward(x):
        return grouped(grouped(stem(x)).relu()[:, :16])

    x = torch.rand(2, 3, 40, 56)
    with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
        forward(x).sum().backward()
        with torch.no_grad():
            head(torch.rand(1, 32, 5, 5))
    rows = {(r["input"], r["weight"]): r for r in _bench().conv_rows(prof.key_averages(group_by_input_shape=True))}
    assert set(rows) == {((2, 3, 40, 56), (16, 3, 7, 7)), ((2, 16, 20, 28), (32, 4, 3, 3)),
                         ((1, 32, 5, 5), (8, 32, 1, 1))}
    r_stem, r_grouped = rows[(2, 3, 40, 56), (16, 3, 7, 7)], rows[(2, 16, 20, 28), (32, 4, 3, 3)]
    assert (r_stem["calls"], r_grouped["calls"]) == (1, 2)
    for r in (r_stem, r_grouped):
        assert r["forward_ms"] > 0 and r["backward_ms"] > 0
    macs = {name: FlopCountAnalysis(m, torch.rand(*shape)).total() for name, m, shape in
            (("stem", stem, (2, 3, 40, 56)), ("grouped", grouped, (2, 16, 20, 28)))}
    assert r_stem["gflop"] * 1e9 == pytest.approx(2 * macs["stem"], rel=1e-9)
    assert r_grouped["gflop"] * 1e9 == pytest.approx(2 * macs["grouped"], rel=1e-9)
    head_row = rows[(1, 32, 5, 5), (8, 32, 1, 1)]
    assert head_row["gflop"] is None and head_row["backward_ms"] == 0.0
