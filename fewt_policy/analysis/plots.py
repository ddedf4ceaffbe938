"""Figures: training curves, FE-EMA alpha over training (Fig. 6), TS-DWT attention (Fig. 7) and
success-rate distributions (Fig. 8). Every function writes a PNG and returns its path."""

from __future__ import annotations

import csv
import json
import os
from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from fewt_io.atomic import atomic_write

from ..modeling_fewt import FEWTPolicy

__all__ = [
    "PlotsConfig",
    "read_metrics",
    "alpha_history",
    "plot_training_curves",
    "plot_alpha",
    "tsdwt_attention",
    "plot_tsdwt_attention",
    "plot_success_distributions",
    "plot_success_vs_step",
    "plot_seed_spread",
]


@dataclass
class PlotsConfig:
    """What ``fewt plots`` draws.

    Args:
        runs: Run directories, each optionally ``LABEL=DIR``: training curves, and FE-EMA's alpha where logged.
        evals: ``LABEL=eval.json`` items, repeatable per label: success-rate distributions.
        out: Folder for the PNGs.
    """

    runs: tuple[str, ...] = ()
    evals: tuple[str, ...] = ()
    out: str = "."

    def __post_init__(self) -> None:
        bad = [e for e in self.evals if "=" not in e]
        if bad:
            raise ValueError(f"PlotsConfig.evals items must be LABEL=eval.json; got {bad}")


def subplots(*args, figsize=None, **kwargs):
    """``(figure, axes)`` like ``pyplot.subplots``, without pyplot: no global backend switch, nothing to close."""
    from matplotlib.figure import Figure  # optional: the analysis extra

    fig = Figure(figsize=figsize)
    return fig, fig.subplots(*args, **kwargs)


def _save(fig, out: str | os.PathLike) -> Path:
    """Save as PNG, atomically; the panel titles and axis labels go into the PNG metadata (read by the tests).

    ``out`` without a suffix gets ``.png`` (and the returned path says so); another suffix is refused.
    """
    out = Path(out)
    if not out.suffix:
        out = out.with_suffix(".png")
    if out.suffix.lower() != ".png":
        raise ValueError(f"figures are written as PNG; got {str(out)!r} (use a .png name)")
    axes = [ax for ax in fig.axes if ax.get_label() != "<colorbar>"]
    description = json.dumps([{"title": ax.get_title(), "xlabel": ax.get_xlabel(), "ylabel": ax.get_ylabel(),
                               "yscale": ax.get_yscale()} for ax in axes])
    return atomic_write(out, lambda tmp: fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight",
                                                     metadata={"Description": description}))


def read_metrics(run_dir: str | os.PathLike) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``metrics.csv`` of a run as ``{column: (steps, values)}`` (empty cells skipped)."""
    path = Path(run_dir) / "metrics.csv"
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist (not a training run directory?)")
    cols: dict[str, list[tuple[int, float]]] = defaultdict(list)
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            step = int(row["step"])
            for k, v in row.items():
                if k != "step" and v not in ("", None):
                    cols[k].append((step, float(v)))
    return {k: (np.array([s for s, _ in v]), np.array([x for _, x in v])) for k, v in cols.items()}


def alpha_history(run_dir: str | os.PathLike) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The logged alpha of every FE-EMA module over training steps."""
    return {k.removeprefix("alpha/"): v for k, v in read_metrics(run_dir).items() if k.startswith("alpha/")}


def plot_training_curves(runs: Mapping[str, str | os.PathLike], out: str | os.PathLike) -> Path:
    """Training L1, KL and validation loss of several runs (``{label: run_dir}``)."""
    fig, axes = subplots(1, 3, figsize=(14, 3.8))
    for label, run in runs.items():
        m = read_metrics(run)
        for ax, key in zip(axes, ("train/l1", "train/kl", "val/loss")):
            if key in m:
                ax.plot(*m[key], label=label, marker="o" if key == "val/loss" else None, ms=3)
    for ax, (key, ylabel) in zip(axes, (("train/l1", "L1 (normalised actions)"), ("train/kl", "KL (nats)"),
                                       ("val/loss", "L1 + w * KL"))):
        ax.set_title(key)
        ax.set_xlabel("training step")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend()
    axes[0].set_yscale("log")
    axes[2].set_yscale("log")  # the first validations (~100) would flatten the rest to a line at 0
    return _save(fig, out)


def plot_alpha(histories: Mapping[str, Mapping[str, tuple[np.ndarray, np.ndarray]]], out: str | os.PathLike) -> Path:
    """Fig. 6: alpha of each FE-EMA module over training (``{run label: alpha_history(run)}``)."""
    fig, ax = subplots(figsize=(7, 3.8))
    for label, hist in histories.items():
        for module, (steps, values) in hist.items():
            short = module.replace("model.backbone.", "")
            ax.plot(steps, values, label=f"{label}: {short}")
    ax.axhline(0.5, color="grey", lw=0.8, ls="--", label="balanced (0.5)")
    ax.set_xlabel("training step")
    ax.set_ylabel("alpha (weight of the spatial branch)")
    ax.set_ylim(0, 1)
    ax.set_title("FE-EMA fusion weight alpha during training")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, out)


@torch.no_grad()
def tsdwt_attention(policy: FEWTPolicy, obs: Mapping[str, torch.Tensor], layer: int | None = None) -> dict:
    """TS-DWT's attention weights and the encoder tokens before and after it, for one observation.

    Returns:
        ``{"weights", "before", "after"}``, each ``(L, C)`` numpy arrays (tokens x channels).
    """
    if not policy.model.ts_dwt:
        raise ValueError("this policy has no TS-DWT block (ts_dwt=False)")
    key = str(layer) if layer is not None else sorted(policy.model.ts_dwt, key=int)[-1]
    block = policy.model.ts_dwt[key]
    seen: dict[str, torch.Tensor] = {}
    h1 = block.register_forward_hook(lambda m, i, o: seen.update(before=i[0], after=o))
    h2 = block.gate.register_forward_hook(lambda m, i, o: seen.update(weights=o))
    try:
        policy.eval()
        policy.predict_action_chunk(dict(obs))
    finally:
        h1.remove()
        h2.remove()
    return {k: v[0].float().cpu().numpy() for k, v in seen.items()}


def _spectrum(x: np.ndarray) -> np.ndarray:
    """|rFFT| along the token axis: ``(L, C) -> (F, C)``, frequency from low to high."""
    return np.abs(np.fft.rfft(x - x.mean(0, keepdims=True), axis=0))


def plot_tsdwt_attention(att: Mapping[str, np.ndarray], out: str | os.PathLike) -> Path:
    """Fig. 7: attention weights, and the encoder output without / with TS-DWT, over channel x frequency."""
    fig, axes = subplots(1, 3, figsize=(17, 4.2), gridspec_kw={"wspace": 0.35})
    panels = (("weights", "TS-DWT attention weights"), ("before", "encoder output without TS-DWT"),
              ("after", "encoder output with TS-DWT"))
    for ax, (key, title) in zip(axes, panels):
        spec = _spectrum(att[key])[1:]  # the constant (DC) bin is removed with the mean
        n_freq, n_chan = spec.shape
        im = ax.imshow(spec, aspect="auto", origin="lower", cmap="viridis",
                       extent=(-0.5, n_chan - 0.5, 0.5, n_freq + 0.5))
        ax.set_title(title)
        ax.set_xlabel("channel")
        ax.set_ylabel("frequency bin along the tokens (1 = lowest)")
        fig.colorbar(im, ax=ax, fraction=0.046, pad=0.03).set_label("|FFT| magnitude")
    fig.suptitle("Frequency content over the encoder tokens, per channel", y=1.02)
    return _save(fig, out)


def plot_success_distributions(groups: Mapping[str, Sequence[str | os.PathLike]], out: str | os.PathLike,
                               metric: str = "success_rate", over: str = "repeated evaluations") -> Path:
    """Fig. 8: violin and box plots of success rates over repeated evaluations.

    Args:
        groups: ``{policy label: [eval JSON paths]}``; each file is one repeated evaluation.
        out: PNG path.
        metric: JSON key to plot (``success_rate``).
        over: What the files of a group repeat, for the title (``"training seeds, TransferCube"``).
    """
    labels, data = [], []
    for label, files in groups.items():
        values = [100 * json.loads(Path(f).read_text())[metric] for f in files]
        if not values:
            raise ValueError(f"no evaluation files for {label!r}")
        labels.append(label)
        data.append(values)
    fig, ax = subplots(figsize=(2.2 + 1.6 * len(labels), 4))
    pos = np.arange(1, len(labels) + 1)
    if all(len(d) > 1 for d in data):
        ax.violinplot(data, positions=pos, showextrema=False)
    ax.boxplot(data, positions=pos, widths=0.25)
    for p, d in zip(pos, data):
        med = float(np.median(d))
        ax.annotate(f"median {med:.0f}%", (p, med), xytext=(8, 4), textcoords="offset points", fontsize=9)
        ax.scatter(np.full(len(d), p), d, s=10, color="k", alpha=0.6, zorder=3)
    ax.set_xticks(pos, labels)
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(-5, 105)
    ax.set_title(f"success rate over {over} ({', '.join(str(len(d)) for d in data)} runs)")
    ax.grid(alpha=0.3, axis="y")
    return _save(fig, out)


def plot_success_vs_step(curves: Mapping[str, Mapping[str, Sequence[float]]], out: str | os.PathLike,
                         threshold: float | None = 0.8, ylabel: str = "success on development seeds (%)",
                         title: str = "") -> Path:
    """Success rate against training step, one line per policy with its band.

    Args:
        curves: ``{label: {"step": [...], "mean": [...], "low": [...], "high": [...]}}``, rates in [0, 1]
            (the band: e.g. a 95% interval of the mean over training seeds).
        out: PNG path.
        threshold: A dashed reference line (``None``: none).
        ylabel: The y axis label.
        title: The panel title.
    """
    fig, ax = subplots(figsize=(6, 3.8))
    for label, c in curves.items():
        step = np.asarray(c["step"])
        line, = ax.plot(step, 100 * np.asarray(c["mean"]), marker="o", label=label)
        ax.fill_between(step, 100 * np.asarray(c["low"]), 100 * np.asarray(c["high"]), color=line.get_color(),
                        alpha=0.15)
    if threshold is not None:
        ax.axhline(100 * threshold, color="grey", ls="--", lw=0.8)
    ax.set(xlabel="training step", ylabel=ylabel, ylim=(-2, 102), title=title)
    ax.grid(alpha=0.3)
    ax.legend()
    return _save(fig, out)


SPREAD_MARKERS = "os^Dv<>p"


def group_styles(groups: Sequence[str]) -> dict[str, dict[str, str]]:
    """A distinct marker and colour for each group (a CPU and precision), so the groups stay apart in print
    as well as in colour.

    Raises:
        ValueError: more groups than there are distinct markers.
    """
    if len(groups) > len(SPREAD_MARKERS):
        raise ValueError(f"at most {len(SPREAD_MARKERS)} groups get distinct markers; "
                         f"got {len(groups)}: {list(groups)}")
    return {g: {"marker": SPREAD_MARKERS[k], "color": f"C{k}"} for k, g in enumerate(groups)}


def plot_seed_spread(panels: Mapping[str, Mapping[str, Mapping]], out: str | os.PathLike, xlabel: str) -> Path:
    """Per-seed results of several variants, one row each: every seed's value as a dot (its marker says
    which CPU and precision ran it) and the mean with its interval over seeds as a bar.

    Args:
        panels: ``{panel title: {row label: {"values": [...], "groups": [...], "mean": m, "low": l, "high": h}}}``,
            rows drawn top to bottom in their order; ``groups`` names each value's CPU and precision
            (a legend entry each); ``low``/``high`` ``None`` for a single seed (no bar).
        out: PNG path.
        xlabel: The x axis label (the measure and its unit).
    """
    if not panels:
        raise ValueError("plot_seed_spread needs at least one panel; got none")
    rows = max(len(p) for p in panels.values())
    fig, axes = subplots(1, len(panels), figsize=(5.5 * len(panels), 0.9 + 0.45 * rows), squeeze=False)
    kinds = sorted({g for p in panels.values() for r in p.values() for g in r["groups"]})
    styles = group_styles(kinds)
    for ax, (title, panel) in zip(axes[0], panels.items()):
        labels = list(panel)
        for y, label in enumerate(labels):
            r = panel[label]
            if r.get("low") is not None:
                ax.errorbar(r["mean"], y, xerr=[[r["mean"] - r["low"]], [r["high"] - r["mean"]]], fmt="|",
                            color="k", ms=14, capsize=4, lw=1.2, zorder=2)
            else:
                ax.plot(r["mean"], y, "|", color="k", ms=14, zorder=2)
            for value, group in zip(r["values"], r["groups"]):
                ax.scatter(value, y, **styles[group], s=28, alpha=0.8, zorder=3, label=group)
        ax.set_yticks(range(len(labels)), labels)
        ax.set_ylim(len(labels) - 0.5, -0.5)  # the first row on top
        ax.set_xlim(left=min([0.0] + [r["low"] for r in panel.values() if r.get("low") is not None]))
        ax.set(xlabel=xlabel, title=title)
        ax.grid(alpha=0.3, axis="x")
        handles, names = ax.get_legend_handles_labels()
        unique = dict(zip(names, handles))  # one entry per CPU and precision
        ax.legend(unique.values(), unique.keys(), fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1))
    return _save(fig, out)
