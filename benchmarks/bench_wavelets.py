"""One-level 2-D DWT speed: freqattn vs pytorch_wavelets vs ptwt vs ``x.clone()`` (the memory floor).

The peers are optional: install them in a separate environment (pytorch_wavelets needs
``setuptools<70``) and run this script with that environment's python; freqattn is imported from the
repository. "freqattn" is the eager path users get (for Haar on float32/float64 CPU tensors, the
compiled kernel of ``freqattn._native``); "freqattn conv path" is the same call with that kernel
disabled (the fallback: one depthwise stride-2 convolution). Usage::

    python3.11 -m venv .venv-peers
    .venv-peers/bin/pip install torch==2.14.1 "setuptools<70" pytorch-wavelets ptwt pywavelets einops
    .venv-peers/bin/python benchmarks/bench_wavelets.py [--repeats 20] [--no-compile]
"""

from __future__ import annotations

import argparse
import logging
import warnings

import torch
from _common import machine, median_ms, table

import freqattn as fa
from freqattn import _native

SHAPES = [(8, 64, 120, 160), (8, 512, 16, 20), (32, 256, 56, 56)]


def _peers(wavelet: str):
    peers = {}
    try:
        from pytorch_wavelets import DWTForward, DWTInverse

        fwd, inv = DWTForward(J=1, wave=wavelet, mode="zero"), DWTInverse(wave=wavelet, mode="zero")
        peers["pytorch_wavelets"] = (lambda x: fwd(x), lambda c: inv(c), lambda x: fwd(x))
    except Exception as err:  # noqa: BLE001 - the peer is optional
        logging.warning("pytorch_wavelets unavailable: %s", err)
    try:
        import ptwt

        peers["ptwt"] = (
            lambda x: ptwt.wavedec2(x, wavelet, level=1, mode="zero"),
            lambda c: ptwt.waverec2(c, wavelet),
            lambda x: ptwt.wavedec2(x, wavelet, level=1, mode="zero"),
        )
    except Exception as err:  # noqa: BLE001
        logging.warning("ptwt unavailable: %s", err)
    return peers


def _time_shape(x: torch.Tensor, dwt, idwt, compiled, peers: dict, repeats: int) -> dict[str, float]:
    y = dwt(x)
    res = {"clone": median_ms(lambda: x.clone(), repeats), "freqattn": median_ms(lambda: dwt(x), repeats)}
    with _native.disabled():
        res["freqattn conv path"] = median_ms(lambda: dwt(x), repeats)
    if compiled is not None:
        compiled(x)
        res["freqattn compiled"] = median_ms(lambda: compiled(x), repeats)
    res["freqattn inverse"] = median_ms(lambda: idwt(y), repeats)
    for name, (fwd, inv, _) in peers.items():
        res[name] = median_ms(lambda f=fwd: f(x), repeats)
        coeffs = fwd(x)
        res[f"{name} inverse"] = median_ms(lambda i=inv, c=coeffs: i(c), repeats)
    x = x.detach().requires_grad_(True)
    few = max(3, repeats // 4)
    res["freqattn fwd+bwd"] = median_ms(lambda: dwt(x).sum().backward(), few)
    for name, (_, _, fwd) in peers.items():
        res[f"{name} fwd+bwd"] = median_ms(lambda f=fwd: sum(t.sum() for t in _flat(f(x))).backward(), few)
    return res


def run(repeats: int, compile_: bool, wavelet: str) -> str:
    """Time every method on every shape; returns a markdown table."""
    dwt, idwt = fa.DWT2d(wavelet, "zero"), fa.IDWT2d(wavelet, "zero")
    compiled = torch.compile(dwt) if compile_ else None
    peers = _peers(wavelet)
    rows = [(shape, _time_shape(torch.randn(*shape), dwt, idwt, compiled, peers, repeats)) for shape in SHAPES]
    cols = list(rows[0][1])
    body = [[str(shape)] + [f"{res[c]:.1f} ({res[c] / res['clone']:.1f}x)" for c in cols] for shape, res in rows]
    kernel = "compiled Haar kernel" if _native.available() else "no compiled kernel: convolution path"
    head = (f"{machine()}; wavelet={wavelet!r}, mode='zero', float32, median of {repeats} runs, ms (x clone); "
            f"freqattn eager: {kernel}")
    return head + "\n\n" + table(["input (B, C, H, W)"] + cols, body)


def _flat(obj):
    if isinstance(obj, torch.Tensor):
        yield obj
    else:
        for o in obj:
            yield from _flat(o)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--no-compile", action="store_true")
    parser.add_argument("--wavelet", default="haar")
    parser.add_argument("--threads", type=int, default=0)
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    warnings.filterwarnings("ignore")
    print(run(args.repeats, not args.no_compile, args.wavelet))


if __name__ == "__main__":
    main()
