"""Wavelet transforms against PyWavelets (the oracle), closed forms and round trips."""

import numpy as np
import pytest
import pywt
import torch

import freqattn as fa

WAVELETS = ["haar", "db2", "sym3", "coif1", "bior2.2"]
MODES = ["zero", "constant", "symmetric", "reflect", "periodic", "periodization"]
SIZES_1D = [2, 3, 8, 11]
SIZES_2D = [(2, 2), (5, 3), (8, 8), (9, 14)]


def _np(t):
    return t.detach().cpu().numpy()


@pytest.mark.parametrize("wavelet", WAVELETS)
@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("n", SIZES_1D)
def test_dwt_matches_pywt(wavelet, mode, n):
    x = np.random.default_rng(n).standard_normal((2, 3, n))
    ra, rd = pywt.dwt(x, wavelet, mode=mode)
    a, d = fa.dwt(torch.from_numpy(x), wavelet, mode)
    assert a.shape == ra.shape and d.shape == rd.shape
    np.testing.assert_allclose(_np(a), ra, atol=1e-10, rtol=0)
    np.testing.assert_allclose(_np(d), rd, atol=1e-10, rtol=0)
    rec = fa.idwt((a, d), wavelet, mode)
    np.testing.assert_allclose(_np(rec), pywt.idwt(ra, rd, wavelet, mode=mode), atol=1e-10, rtol=0)
    np.testing.assert_allclose(_np(rec)[..., :n], x, atol=1e-10, rtol=0)


@pytest.mark.parametrize("wavelet", WAVELETS)
@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("size", SIZES_2D)
def test_dwt2_matches_pywt(wavelet, mode, size):
    x = np.random.default_rng(sum(size)).standard_normal((2, 3, *size))
    ref_a, ref_d = pywt.dwt2(x, wavelet, mode=mode)
    a, d = fa.dwt2(torch.from_numpy(x), wavelet, mode)
    for ours, ref in zip((a, *d), (ref_a, *ref_d)):
        assert ours.shape == ref.shape
        np.testing.assert_allclose(_np(ours), ref, atol=1e-10, rtol=0)
    rec = fa.idwt2((a, d), wavelet, mode)
    np.testing.assert_allclose(_np(rec), pywt.idwt2((ref_a, ref_d), wavelet, mode=mode), atol=1e-10, rtol=0)
    np.testing.assert_allclose(_np(rec)[..., : size[0], : size[1]], x, atol=1e-10, rtol=0)


@pytest.mark.parametrize("mode", ["zero", "symmetric", "reflect", "periodization"])
@pytest.mark.parametrize("size", [(16, 20), (15, 21)])
def test_dwt2_float32_tolerance(mode, size):
    x = np.random.default_rng(0).standard_normal((4, 8, *size)).astype(np.float32)
    ref_a, ref_d = pywt.dwt2(x.astype(np.float64), "haar", mode=mode)
    y = fa.DWT2d("haar", mode)(torch.from_numpy(x))
    assert y.shape == (4, 8, 4, *ref_a.shape[-2:])
    for k, ref in enumerate((ref_a, *ref_d)):
        np.testing.assert_allclose(_np(y[:, :, k]), ref, atol=1e-5, rtol=0)
    rec = fa.IDWT2d("haar", mode)(y, size=size)
    np.testing.assert_allclose(_np(rec), x, atol=1e-5, rtol=0)


def test_haar_2x2_closed_form():
    a, b, c, d = 1.0, 2.0, 5.0, 11.0
    x = torch.tensor([[[a, b], [c, d]]], dtype=torch.float64)
    ca, (ch, cv, cd) = fa.dwt2(x, "haar")
    assert ca.item() == pytest.approx((a + b + c + d) / 2)
    assert ch.item() == pytest.approx((a + b - c - d) / 2)  # top minus bottom: horizontal edges
    assert cv.item() == pytest.approx((a - b + c - d) / 2)  # left minus right: vertical edges
    assert cd.item() == pytest.approx((a - b - c + d) / 2)
    ca1, cd1 = fa.dwt(torch.tensor([a, b], dtype=torch.float64), "haar")
    assert cd1.item() == pytest.approx((a - b) / np.sqrt(2))


@pytest.mark.parametrize("wavelet", ["haar", "db3", "bior1.3"])
@pytest.mark.parametrize("mode", ["zero", "symmetric", "periodization"])
@pytest.mark.parametrize("level", [1, 2, 3])
def test_wavedec2_matches_pywt(wavelet, mode, level):
    x = np.random.default_rng(level).standard_normal((2, 37, 29))
    ref = pywt.wavedec2(x, wavelet, mode=mode, level=level)
    ours = fa.wavedec2(torch.from_numpy(x), wavelet, mode, level=level)
    assert len(ours) == len(ref) == level + 1
    np.testing.assert_allclose(_np(ours[0]), ref[0], atol=1e-10, rtol=0)
    for bands, ref_bands in zip(ours[1:], ref[1:]):
        for band, ref_band in zip(bands, ref_bands):
            np.testing.assert_allclose(_np(band), ref_band, atol=1e-10, rtol=0)
    rec = fa.waverec2(ours, wavelet, mode)
    ref_rec = pywt.waverec2(ref, wavelet, mode=mode)
    np.testing.assert_allclose(_np(rec), ref_rec, atol=1e-10, rtol=0)


@pytest.mark.parametrize("wavelet", ["haar", "db2"])
def test_wavedec_matches_pywt_default_level(wavelet):
    x = np.random.default_rng(1).standard_normal((3, 45))
    ref = pywt.wavedec(x, wavelet, mode="symmetric")
    ours = fa.wavedec(torch.from_numpy(x), wavelet, "symmetric")
    assert len(ours) == len(ref)
    for o, r in zip(ours, ref):
        np.testing.assert_allclose(_np(o), r, atol=1e-10, rtol=0)
    rec = fa.waverec(ours, wavelet, "symmetric")
    np.testing.assert_allclose(_np(rec), pywt.waverec(ref, wavelet, mode="symmetric"), atol=1e-10)


@pytest.mark.parametrize("wavelet", ["haar", "db2", "sym4"])
def test_energy_preserved_for_orthogonal_wavelets(wavelet):
    # rel=1e-9: pywt's sym4 filters are orthonormal to about 1e-12 only
    x = torch.randn(2, 3, 16, 24, dtype=torch.float64)
    ca, bands = fa.dwt2(x, wavelet, "periodization")
    energy = ca.pow(2).sum() + sum(b.pow(2).sum() for b in bands)
    assert energy.item() == pytest.approx(x.pow(2).sum().item(), rel=1e-9)
    a, d = fa.dwt(x, wavelet, "periodization")
    assert (a.pow(2).sum() + d.pow(2).sum()).item() == pytest.approx(x.pow(2).sum().item(), rel=1e-9)


@pytest.mark.parametrize("wavelet", ["haar", "db2"])
def test_gradcheck(wavelet):
    x = torch.randn(1, 2, 5, 6, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda t: fa.DWT2d(wavelet, "symmetric")(t), (x,))
    y = torch.randn(1, 2, 4, 3, 4, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda t: fa.IDWT2d(wavelet, "zero")(t), (y,))
    s = torch.randn(2, 7, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda t: fa.dwt(t, wavelet, "reflect")[1], (s,))
    assert torch.autograd.gradcheck(lambda t: fa.idwt((t, t), wavelet, "periodization"), (s,))


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_half_precision(dtype):
    x = torch.randn(2, 4, 9, 12)
    ref = fa.DWT2d()(x)
    y = fa.DWT2d()(x.to(dtype))
    assert y.dtype == dtype
    torch.testing.assert_close(y.float(), ref, atol=5e-2, rtol=2e-2)
    rec = fa.IDWT2d()(y, size=(9, 12))
    assert rec.dtype == dtype
    torch.testing.assert_close(rec.float(), x, atol=1e-1, rtol=2e-2)


def test_channels_last_input():
    x = torch.randn(2, 8, 10, 14)
    y = fa.DWT2d("db2", "symmetric")(x.to(memory_format=torch.channels_last))
    torch.testing.assert_close(y, fa.DWT2d("db2", "symmetric")(x))


def test_modules_stack_bands_in_pywt_order():
    x = torch.randn(2, 3, 6, 8, dtype=torch.float64)
    y = fa.DWT2d()(x)
    ca, (ch, cv, cd) = pywt.dwt2(x.numpy(), "haar", mode="zero")
    for k, ref in enumerate((ca, ch, cv, cd)):
        np.testing.assert_allclose(_np(y[:, :, k]), ref, atol=1e-12)
    y1 = fa.DWT1d("db2", "zero")(x[..., 0, :])
    assert y1.shape == (2, 3, 2, 5)
    torch.testing.assert_close(fa.IDWT1d("db2", "zero")(y1, length=8), x[..., 0, :])


def test_pywt_wavelet_object_accepted():
    x = torch.randn(3, 10, dtype=torch.float64)
    a, _ = fa.dwt(x, pywt.Wavelet("db2"))
    np.testing.assert_allclose(_np(a), pywt.dwt(x.numpy(), "db2", mode="zero")[0], atol=1e-12)


@pytest.mark.slow
def test_torch_compile_matches_eager():
    def roundtrip(t):
        return fa.IDWT2d()(fa.DWT2d()(t), size=t.shape[-2:])

    x = torch.randn(2, 4, 12, 16)
    compiled = torch.compile(fa.DWT2d())
    torch.testing.assert_close(compiled(x), fa.DWT2d()(x))
    torch.testing.assert_close(torch.compile(roundtrip)(x), x, atol=1e-5, rtol=1e-5)


@pytest.mark.slow
@pytest.mark.parametrize("wavelet", ["haar", "db2", "bior2.2"])
@pytest.mark.parametrize("mode", ["zero", "symmetric", "periodization"])
def test_whole_graph_compiles_for_any_wavelet_and_matches_pywt(wavelet, mode):
    # fullgraph: a graph break (e.g. a call into pywt's Cython objects) is an error, not a slow path
    torch._dynamo.reset()  # each case recompiles the same code: stay under dynamo's recompile limit
    def forward(t1, t2):
        return fa.dwt(t1, wavelet, mode), fa.dwt2(t2, wavelet, mode), fa.DWT1d(wavelet, mode)(t1)

    x1, x2 = torch.randn(2, 3, 13, dtype=torch.float64), torch.randn(2, 3, 11, 14, dtype=torch.float64)
    (ca, cd), (a2, (h2, v2, d2)), bands = torch.compile(forward, backend="aot_eager", fullgraph=True)(x1, x2)
    ref1 = pywt.dwt(x1.numpy(), wavelet, mode=mode)
    ref2 = pywt.dwt2(x2.numpy(), wavelet, mode=mode)
    for ours, theirs in zip((ca, cd, bands[..., 0, :], bands[..., 1, :]), ref1 + ref1):
        np.testing.assert_allclose(_np(ours), theirs, atol=1e-10)
    for ours, theirs in zip((a2, h2, v2, d2), (ref2[0], *ref2[1])):
        np.testing.assert_allclose(_np(ours), theirs, atol=1e-10)
    inverse = torch.compile(lambda c: fa.idwt(c, wavelet, mode), backend="aot_eager", fullgraph=True)
    np.testing.assert_allclose(_np(inverse((ca, cd))), pywt.idwt(*ref1, wavelet, mode=mode), atol=1e-10)


def test_max_level_matches_pywt():
    for name in ["haar", "db2", "db4", "sym5", "bior2.2", "coif3", "dmey"]:
        for n in [0, 1, 2, 3, 5, 7, 8, 9, 31, 32, 33, 100, 1000, 4097]:
            assert fa.dwt_max_level(n, name) == pywt.dwt_max_level(n, pywt.Wavelet(name).dec_len), (name, n)


@pytest.mark.slow
def test_onnx_export_matches_onnxruntime(tmp_path):
    ort = pytest.importorskip("onnxruntime")

    class RoundTrip(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.dwt, self.idwt = fa.DWT2d("db2", "symmetric"), fa.IDWT2d("db2", "symmetric")

        def forward(self, x):
            y = self.dwt(x)
            return y, self.idwt(y * 2.0, size=(11, 14))

    model = RoundTrip().eval()
    x = torch.randn(2, 3, 11, 14)
    path = tmp_path / "dwt.onnx"
    torch.onnx.export(model, (x,), str(path), opset_version=17)
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    outs = sess.run(None, {sess.get_inputs()[0].name: x.numpy()})
    for ours, theirs in zip(model(x), outs):
        np.testing.assert_allclose(_np(ours), theirs, atol=1e-5, rtol=0)


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: fa.dwt2(torch.randn(4, 4), "nope"), "unknown wavelet 'nope'"),
        (lambda: fa.dwt2(torch.randn(4, 4), "haar", "wrap"), "unknown mode 'wrap'"),
        (lambda: fa.dwt(torch.randn(4, 1), "haar", "reflect"), "greater than 1"),
        (lambda: fa.dwt2(torch.randn(4), "haar"), "at least 2 dimensions"),
        (lambda: fa.dwt2(torch.ones(4, 4, dtype=torch.int64)), "floating-point"),
        (lambda: fa.DWT2d("haar", "bogus"), "unknown mode 'bogus'"),
        (lambda: fa.IDWT2d()(torch.randn(2, 3, 3, 4, 4)), r"stacked bands \(\.\.\., 4"),
        (lambda: fa.idwt2((torch.randn(2, 2), (torch.randn(2, 3), None, None))), "same shape"),
        (lambda: fa.wavedec(torch.randn(8), level=-1), "non-negative"),
    ],
)
def test_bad_input_raises(call, match):
    with pytest.raises(ValueError, match=match):
        call()
