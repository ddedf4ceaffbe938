"""The compiled Haar kernel (the eager fast path) against pywt and the convolution path it replaces."""

import numpy as np
import pytest
import pywt
import torch
import torch.autograd.forward_ad as fwad

import freqattn as fa
from freqattn import _native


@pytest.fixture
def fresh_library(monkeypatch, tmp_path):
    """A build into an empty cache directory; the process-wide library is restored afterwards."""
    monkeypatch.setenv("FREQATTN_CACHE_DIR", str(tmp_path))
    _native._library.cache_clear()
    yield tmp_path
    monkeypatch.undo()
    _native._library.cache_clear()


@pytest.fixture
def kernel_calls(monkeypatch):
    """The kinds ("dwt2", "idwt2") of every call into the compiled kernel, in order."""
    if not _native.available():
        pytest.skip("no compiled kernel here")
    calls = []
    real = _native._run
    monkeypatch.setattr(_native, "_run", lambda kind, src, *a: calls.append(kind) or real(kind, src, *a))
    return calls


def test_kernel_builds_where_a_compiler_exists(fresh_library):
    if _native._compiler() is None:
        pytest.skip("no C compiler on this machine: the convolution path is used")
    assert _native.available()
    built = sorted(p.name for p in fresh_library.iterdir())
    assert len(built) == 1 and built[0].startswith("haar-") and built[0].endswith(".so")  # no temporary left


def test_without_a_compiler_the_convolution_path_gives_the_same_result(fresh_library, monkeypatch):
    monkeypatch.setenv("CC", str(fresh_library / "no-such-compiler"))
    assert not _native.available()
    x = torch.randn(2, 3, 6, 8, dtype=torch.float64)
    ca, (ch, cv, cd) = fa.dwt2(x)
    ref_a, (ref_h, ref_v, ref_d) = pywt.dwt2(x.numpy(), "haar", mode="zero")
    for ours, ref in zip((ca, ch, cv, cd), (ref_a, ref_h, ref_v, ref_d)):
        np.testing.assert_allclose(ours.numpy(), ref, atol=1e-12)
    bands = torch.ops.freqattn.haar_dwt2(x)  # the op itself, called directly: its PyTorch arithmetic
    np.testing.assert_allclose(bands.numpy(), np.stack([ref_a, ref_h, ref_v, ref_d], axis=-3), atol=1e-12)


def test_native_path_is_taken_only_where_it_applies(kernel_calls):
    calls = kernel_calls
    x = torch.randn(2, 4, 8, 10)
    fa.DWT2d()(x)
    assert calls == ["dwt2"]
    fa.DWT2d()(x.to(memory_format=torch.channels_last))  # channels_last: the convolution path
    fa.DWT2d()(x.half())  # half precision: the convolution path
    fa.DWT2d("db2")(x)  # not Haar
    torch.jit.trace(fa.DWT2d(), x, check_trace=False)  # tracing (fvcore, the TorchScript ONNX exporter)
    with _native.disabled():
        fa.DWT2d()(x)
        torch.ops.freqattn.haar_dwt2(x)  # called directly: the op's PyTorch arithmetic
    assert calls == ["dwt2"]


@pytest.mark.parametrize("op, shape", [("haar_dwt2", (2, 3, 6, 8)), ("haar_idwt2", (2, 3, 4, 3, 4))])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64, torch.bfloat16])
def test_ops_are_registered_for_compile_export_and_autograd(op, shape, dtype):
    # torch.library's own check: schema, fake implementation, autograd registration, dispatch.
    x = torch.randn(*shape, dtype=dtype, requires_grad=dtype != torch.bfloat16)
    torch.library.opcheck(getattr(torch.ops.freqattn, op).default, (x,))


def test_ops_compile_as_one_node_and_run_the_kernel(kernel_calls):
    calls = kernel_calls
    x = torch.randn(2, 3, 8, 6)
    dwt, idwt = fa.DWT2d(), fa.IDWT2d()
    f = torch.compile(lambda t: idwt(dwt(t) * 2), backend="aot_eager", fullgraph=True)
    torch.testing.assert_close(f(x), 2 * x)
    assert calls == ["dwt2", "idwt2"]  # the compiled graph calls the kernel on the real tensors
    xg = x.clone().requires_grad_()
    g = torch.compile(lambda t: dwt(t).pow(2).sum(), backend="aot_eager", fullgraph=True)
    (grad,) = torch.autograd.grad(g(xg), xg)  # through the op's registered gradient
    torch.testing.assert_close(grad, 2 * x)  # orthogonal: the energy's gradient is 2x
    # an exported program is portable: plain PyTorch operators, no freqattn op (it loads without freqattn)
    exported = torch.export.export(fa.DWT2d(), (x,))
    targets = {str(n.target) for n in exported.graph.nodes if n.op == "call_function"}
    assert not any("freqattn" in t for t in targets), targets
    torch.testing.assert_close(exported.module()(x), fa.DWT2d()(x))


@pytest.mark.parametrize("dtype, atol", [(torch.float32, 1e-6), (torch.float64, 1e-12)])
@pytest.mark.parametrize("shape", [(2, 3, 8, 10), (5, 7, 9), (6, 4), (1, 1, 2, 2), (2, 16, 64, 48)])
@pytest.mark.parametrize("mode", ["zero", "symmetric", "periodization"])
def test_native_equals_convolution_path(shape, mode, dtype, atol):
    x = torch.randn(*shape, dtype=dtype)
    fast = fa.DWT2d("haar", mode)(x)
    with _native.disabled():
        slow = fa.DWT2d("haar", mode)(x)
        slow_rec = fa.IDWT2d("haar", mode)(slow, size=shape[-2:])
    torch.testing.assert_close(fast, slow, atol=atol, rtol=0)
    torch.testing.assert_close(fa.IDWT2d("haar", mode)(fast, size=shape[-2:]), slow_rec, atol=atol, rtol=0)


def test_native_gradients():
    x = torch.randn(2, 3, 6, 4, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(fa.DWT2d(), (x,))
    assert torch.autograd.gradgradcheck(fa.DWT2d(), (x,))
    y = torch.randn(2, 3, 4, 3, 2, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(fa.IDWT2d(), (y,))
    assert torch.autograd.gradgradcheck(fa.IDWT2d(), (y,))


def test_native_rejects_odd_sizes():
    with pytest.raises(ValueError, match="even H and W"):
        _native.haar_dwt2(torch.randn(3, 5))


def test_native_path_keeps_torch_func_and_forward_ad_working():
    x = torch.randn(3, 2, 4, 6, dtype=torch.float64)
    batched = torch.func.vmap(fa.DWT2d())(x)
    torch.testing.assert_close(batched, fa.DWT2d()(x))
    grad = torch.func.grad(lambda t: fa.DWT2d()(t).pow(2).sum())(x)
    torch.testing.assert_close(grad, 2 * x)  # orthogonal: the energy's gradient is 2x
    _, tangent = torch.func.jvp(fa.DWT2d(), (x,), (torch.ones_like(x),))
    torch.testing.assert_close(tangent, fa.DWT2d()(torch.ones_like(x)))
    with fwad.dual_level():
        out = fa.IDWT2d()(fwad.make_dual(fa.DWT2d()(x), fa.DWT2d()(x)))
        torch.testing.assert_close(fwad.unpack_dual(out).tangent, x)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64, torch.bfloat16])
def test_torch_fallback_is_the_kernels_arithmetic(dtype):
    # The fallback the kernel's backward and jvp take for tensors it turns away, against pywt.
    pywt = pytest.importorskip("pywt")
    x = torch.randn(2, 3, 6, 8, dtype=torch.float64)
    ref = np.stack(pywt.dwt2(x.numpy(), "haar")[0:1] + tuple(pywt.dwt2(x.numpy(), "haar")[1]), axis=-3)
    y = _native.haar_dwt2_torch(x.to(dtype))
    torch.testing.assert_close(y.double(), torch.from_numpy(ref), atol=0.05 if dtype == torch.bfloat16 else 1e-6,
                               rtol=0)
    torch.testing.assert_close(_native.haar_idwt2_torch(y).double(), x, atol=0.1 if dtype == torch.bfloat16 else 1e-6,
                               rtol=0)


def test_backward_rechecks_its_gradient(monkeypatch):
    # The forward runs the kernel; the backward runs where the kernel is turned away (disabled()),
    # so it must take the torch ops: a kernel call in the backward fails the test.
    x = torch.randn(2, 3, 6, 4, dtype=torch.float64, requires_grad=True)
    y = fa.DWT2d()(x)
    g = torch.randn(y.shape, dtype=torch.float64)
    with _native.disabled():
        (ref,) = torch.autograd.grad(fa.DWT2d()(x), x, g)
        monkeypatch.setattr(_native, "_run", lambda *a: pytest.fail("the backward called the kernel"))
        (gx,) = torch.autograd.grad(y, x, g)
    torch.testing.assert_close(gx, ref)
