"""FLOP counting against closed forms (fvcore convention: 1 multiply-add = 1 flop)."""

import pytest
import torch

import freqattn as fa

pytest.importorskip("fvcore")
from freqattn.analysis import count_flops  # noqa: E402


def test_ema_flops_closed_form():
    c, g, h, w = 512, 32, 15, 20
    cg = c // g
    report = count_flops(fa.EMA(c), torch.randn(1, c, h, w))
    assert report.unsupported == {}
    ops = report.by_operator
    assert ops["conv"] == 9 * c * cg * h * w + c * cg * (h + w)  # conv3x3 + conv1x1 (no bias)
    assert ops["matmul"] == 2 * c * h * w
    assert ops["sigmoid"] == c * (h + w) + g * h * w
    assert ops["softmax"] == 5 * 2 * c


def test_feema_has_fewer_flops_more_params_than_ema():
    x = torch.randn(1, 512, 15, 20)
    ema, feema = count_flops(fa.EMA(512), x), count_flops(fa.FEEMA(512), x)
    assert feema.unsupported == {}
    assert feema.params > ema.params
    assert feema.total < ema.total
    # the sub-band convolution sees ceil(15/2) x ceil(20/2) = 80 positions
    assert feema.by_module["freq_conv"] == 80 * 32 * 64 * 8 * 9


def test_without_handles_elementwise_ops_are_reported():
    report = count_flops(fa.EMA(64, factor=8), torch.randn(1, 64, 8, 8), elementwise=False)
    assert "aten::sigmoid" in report.unsupported
