"""The comparison study's report, from its JSON files alone: tables, effects, curve, time to 80%.

Everything here reads the per-rollout records, so the numbers can be recomputed from the files by
anyone (``python -m experiments.comparison report``).
"""

from __future__ import annotations

import json
import math
import statistics
from collections import defaultdict
from pathlib import Path

from scipy.stats import t

from fewt_io.atomic import atomic_write_text
from fewt_policy import stats
from fewt_policy.analysis.plots import plot_success_vs_step
from sim_tasks.catalog import ENVS

from .common import table
from .paper import PAPER, PAPER_STAGES, paper_stages

BASELINE = "act"
PRESET_ORDER = ("act", "fe_ema_act", "fewt")  # the figure's columns
THRESHOLD = 0.8  # the "time to 80%" of the development curve

__all__ = ["curve_summary", "effects", "headline", "main_table", "paper_table", "plot_cams", "replace_block",
           "report", "stage_counts", "time_to_threshold", "write_block"]


def _pct(k: int, n: int) -> str:
    lo, hi = stats.wilson_interval(k, n)
    return f"{100 * k / n:.0f}% ({100 * lo:.0f}-{100 * hi:.0f})"


def _by_preset(rows: list[dict]) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = defaultdict(list)
    for r in sorted(rows, key=lambda r: r["seed"]):
        out[r["preset"]].append(r)
    return dict(out)


def test_outcomes(runs: list[dict]) -> dict[int, dict[int, bool]]:
    """``{training seed: {test rollout seed: success}}`` of one preset's runs."""
    return {r["seed"]: {ro["seed"]: ro["success"] for ro in r["test"]["rollouts"]} for r in runs}


def _precision(runs: list[dict]) -> str:
    kinds = sorted({f"{r['cpu']}, {'bf16' if r['bf16'] else 'fp32'}" for r in runs})
    return "; ".join(kinds)


def main_table(rows: list[dict]) -> str:
    """Per preset: pooled test successes with the Wilson interval, each seed's count, minutes, CPU."""
    out = []
    for preset, runs in _by_preset(rows).items():
        k = sum(r["test"]["successes"] for r in runs)
        n = sum(r["test"]["episodes"] for r in runs)
        per_seed = ", ".join(f"{r['test']['successes']}/{r['test']['episodes']}" for r in runs)
        minutes = statistics.median(r["train_seconds"] / 60 for r in runs if r.get("train_seconds"))
        out.append([preset, str(len(runs)), f"{k}/{n}", _pct(k, n), per_seed, f"{minutes:.0f}", _precision(runs)])
    return table(["preset", "training seeds", "test successes", "pooled (Wilson 95%)", "per seed (seeds in order)",
                   "median train min", "CPU, precision"], out)


def stage_counts(run: dict) -> dict[str, int]:
    """How many of a run's test rollouts reached each of its task's stages (``max_stage`` counts from 1)."""
    names = run["test"]["stage_names"]
    return {name: sum(ro["max_stage"] >= j + 1 for ro in run["test"]["rollouts"]) for j, name in enumerate(names)}


def paper_table(rows: list[dict]) -> str:
    """The paper's Table III stages for the study's task: per preset, the test rollouts pooled over
    training seeds, in % with the Wilson interval, and the paper's % (50 rollouts of one run) after a slash."""
    tasks = {r["task"] for r in rows}
    if len(tasks) != 1:
        raise ValueError(f"a study's rows hold one task; these hold {sorted(tasks)}")
    task = tasks.pop()
    if task not in PAPER_STAGES:
        return f"(the paper's Table III has no {task})"
    out = []
    for preset, runs in _by_preset(rows).items():
        if preset not in PAPER:
            continue
        counts = [stage_counts(r) for r in runs]
        n = sum(r["test"]["episodes"] for r in runs)
        out.append([preset, str(len(runs)), *(f"{_pct(sum(c[stage] for c in counts), n)} / {paper}"
                                               for stage, paper in paper_stages(preset, task).items())])
    return table(["preset", "training seeds", *(f"{stage}: ours / paper" for stage in PAPER_STAGES[task])], out)


def effects(rows: list[dict], baseline: str = BASELINE) -> tuple[str, list[dict]]:
    """Each preset minus ``baseline`` on the training seeds both have: the table and its rows."""
    groups = _by_preset(rows)
    if baseline not in groups:
        return f"(no {baseline} runs yet)", []
    base = test_outcomes(groups[baseline])
    lines, found = [], []
    for preset, runs in groups.items():
        if preset == baseline:
            continue
        other = test_outcomes(runs)
        seeds = sorted(set(base) & set(other))
        if not seeds:
            continue
        boot = stats.paired_bootstrap(base, other)
        diffs = list(stats.per_seed_differences(base, other).values())
        rollout_seeds = sorted(set.intersection(*(set(base[s]) & set(other[s]) for s in seeds)))
        a = [base[s][r] for s in seeds for r in rollout_seeds]
        b = [other[s][r] for s in seeds for r in rollout_seeds]
        p_mcnemar, a_only, b_only = stats.mcnemar_exact(a, b)
        p_fisher = stats.fisher_exact(sum(a), len(a), sum(b), len(b))
        t = stats.seed_t_interval(base, other) if len(seeds) >= 2 else None
        sd = statistics.stdev(diffs) if len(diffs) >= 2 else float("nan")
        need = stats.seeds_needed(sd, boot.estimate) if not math.isnan(sd) else None
        detectable = stats.detectable_effect(sd, len(diffs)) if not math.isnan(sd) else None
        found.append({"preset": preset, "seeds": seeds, "bootstrap": boot, "t": t, "mcnemar": p_mcnemar,
                      "fisher": p_fisher, "discordant": (a_only, b_only), "per_seed": diffs, "seeds_needed": need,
                      "detectable": detectable})
        t_text = f"{100 * t.estimate:+.1f} ({100 * t.low:+.1f} to {100 * t.high:+.1f})" if t else "-"
        verdict = _verdict(boot, t, len(seeds), need, detectable)
        lines.append([f"{preset} − {baseline}", str(len(seeds)),
                      f"{100 * boot.estimate:+.1f} ({100 * boot.low:+.1f} to {100 * boot.high:+.1f})", t_text,
                      ", ".join(f"{100 * d:+.0f}" for d in diffs), f"{p_mcnemar:.3g} ({a_only} vs {b_only})",
                      f"{p_fisher:.3g}", verdict])
    if not lines:
        return f"(no other preset shares a finished training seed with {baseline} yet)", found
    header = ["effect (points)", "seeds", "paired bootstrap 95%", "t over seeds 95%", "per seed",
              "McNemar exact p (only-baseline vs only-other)", "Fisher exact p (pooled)", "verdict"]
    return table(header, lines), found


def curve_summary(runs: list[dict]) -> dict[str, list[float]]:
    """Mean development success over seeds at each kept step, with a 95% t band over seeds."""

    by_step: dict[int, list[float]] = defaultdict(list)
    for r in runs:
        for c in r["dev_curve"]:
            by_step[c["step"]].append(c["successes"] / c["episodes"])
    steps = sorted(by_step)
    out: dict[str, list[float]] = {"step": steps, "mean": [], "low": [], "high": []}
    for s in steps:
        v = by_step[s]
        m = statistics.fmean(v)
        half = t.ppf(0.975, len(v) - 1) * statistics.stdev(v) / math.sqrt(len(v)) if len(v) > 1 else 0.0
        out["mean"].append(m)
        out["low"].append(max(0.0, m - half))
        out["high"].append(min(1.0, m + half))
    return out


def time_to_threshold(run: dict, threshold: float = THRESHOLD) -> tuple[int, float | None] | None:
    """The first kept checkpoint at or above ``threshold`` on development seeds: ``(step, minutes)``."""
    for c in sorted(run["dev_curve"], key=lambda c: c["step"]):
        if c["successes"] / c["episodes"] >= threshold:
            return c["step"], (c["train_seconds"] / 60 if c.get("train_seconds") else None)
    return None


def threshold_table(rows: list[dict], threshold: float = THRESHOLD) -> str:
    out = []
    for preset, runs in _by_preset(rows).items():
        hits = [time_to_threshold(r, threshold) for r in runs]
        reached = [h for h in hits if h is not None]
        each = ", ".join(f"{h[0]}" if h else "never" for h in hits)
        if len(reached) * 2 > len(runs):  # the median exists only when most seeds reach it
            steps = sorted([h[0] for h in hits if h] + [math.inf] * (len(hits) - len(reached)))
            minutes = sorted([h[1] for h in reached if h[1] is not None] + [math.inf] * (len(hits) - len(reached)))
            med_step, med_min = statistics.median(steps), statistics.median(minutes)
            med = f"{med_step:.0f} steps, {med_min:.0f} min"
        else:
            med = "not reached by most seeds"
        out.append([preset, f"{len(reached)}/{len(runs)}", each, med, _precision(runs)])
    return table(["preset", f"seeds reaching {100 * threshold:.0f}%", "first step at or above (per seed)",
                   "median over seeds", "CPU, precision"], out)


def curve_title(rows: list[dict]) -> str:
    """The curve figure's title: the study's task(s) by environment name and its recipe, read from the
    JSON files (a lever's definition, where the study has one), and the development rollouts per point."""
    names = {task: env for env, task in ENVS.items()}
    tasks = ", ".join(names.get(task, task) for task in sorted({r["task"] for r in rows}))
    levers = {json.dumps(r.get("lever"), sort_keys=True) for r in rows}
    recipe = "cpu recipe"
    if len(levers) > 1:
        recipe += " (several levers)"
    elif levers != {"null"}:
        lever = json.loads(levers.pop())
        recipe += " (" + ", ".join(f"{k} {'+'.join(map(str, v)) if isinstance(v, list) else v}"
                                   for k, v in lever.items() if v) + ")"
    n_dev = sorted({c["episodes"] for r in rows for c in r["dev_curve"]})
    return f"{tasks}, {recipe}: mean over seeds, 95% t band ({'/'.join(map(str, n_dev))} dev rollouts per point)"


def plot_curves(rows: list[dict], out: str | Path) -> Path:
    """The development curves of every preset, the mean over its training seeds with a t band."""
    groups = _by_preset(rows)
    labels = {p: f"{p} ({len(runs)} seed{'s' * (len(runs) != 1)})" for p, runs in groups.items()}
    return plot_success_vs_step({labels[p]: curve_summary(runs) for p, runs in groups.items()}, out,
                                threshold=THRESHOLD, title=curve_title(rows))


def plot_cams(cams: list[dict], rows: list[dict], out: str | Path) -> Path:
    """Every run's LayerCAM (``experiments.comparison.load_cams``): a row per training seed (its own frame),
    a column per preset, each panel titled with the run's test successes from ``rows``."""
    from fewt_policy.analysis.gradcam import cam_grid

    presets = [p for p in PRESET_ORDER if any(c["preset"] == p for c in cams)]
    presets += sorted({c["preset"] for c in cams} - set(presets))
    tests = {(r["preset"], r["seed"]): r["test"] for r in rows}
    grid = []
    for seed in sorted({c["seed"] for c in cams}):
        of_seed = {c["preset"]: c for c in cams if c["seed"] == seed}
        first = next(iter(of_seed.values()))
        heats = []
        for preset in presets:
            test = tests.get((preset, seed))
            name = preset + (f" ({test['successes']}/{test['episodes']})" if test else "")
            heats.append((name, of_seed[preset]["heat"] if preset in of_seed else None))
        grid.append((f"seed {seed}", first["image"], heats))
    c = cams[0]
    return cam_grid(grid, out, method=c["method"],
                    title=f"LayerCAM of the first action's L2 norm at backbone layer4, final weights; frame "
                          f"{c['frame']} of each seed's own {c['episode']} (test successes in brackets)")


def demonstrations_check(rows: list[dict]) -> str:
    """Whether the presets of each training seed trained on the same demonstrations.

    A seed's demonstrations are recorded again on every machine that trains one of its runs, so the
    pairing rests on recording being repeatable there. Each run keeps digests of its demonstrations
    (``data_digest``: the trajectories, and the rendered images apart); runs from before that are
    named as unchecked. Returns one line per training seed."""
    lines = []
    for seed in sorted({r["seed"] for r in rows}):
        runs = sorted((r for r in rows if r["seed"] == seed), key=lambda r: r["preset"])
        kept = [r for r in runs if r.get("data_digest")]
        unchecked = ", ".join(r["preset"] for r in runs if not r.get("data_digest"))
        if len(runs) == 1:
            line = f"seed {seed}: one run so far ({runs[0]['preset']}), nothing to compare"
        elif len(kept) < 2:
            line = f"seed {seed}: not checked (digests kept by {len(kept)} of its {len(runs)} runs)"
        else:
            same = {part: len({r["data_digest"][part] for r in kept}) == 1 for part in ("trajectories", "images")}
            names = ", ".join(r["preset"] for r in kept)
            if all(same.values()):
                line = f"seed {seed}: {names} trained on identical demonstrations"
            elif same["trajectories"]:
                line = (f"seed {seed}: {names} trained on the same trajectories; the rendered images differ "
                        "(the software renderer compiles for each CPU)")
            else:
                line = f"seed {seed}: **{names} trained on different trajectories**: the pairing does not hold"
            if unchecked:
                line += f"; {unchecked} not checked (no digest kept)"
        lines.append(f"- {line}")
    return "\n".join(lines)


def report(rows: list[dict]) -> str:
    """The markdown report."""
    if not rows:
        return "(no finished runs)"
    parts = ["#### Test seeds: success per preset", main_table(rows), "",
             "#### Beside the paper's Table III (test seeds pooled; the paper's %: one run, 50 rollouts)",
             paper_table(rows), "",
             "#### Effects against ACT (paired by training seed and rollout seed)", effects(rows)[0], "",
             f"#### Time to {100 * THRESHOLD:.0f}% on development seeds", threshold_table(rows), "",
             "#### The same demonstrations for every preset of a seed (digests kept with each run)",
             demonstrations_check(rows)]
    return "\n".join(parts)


def headline(rows: list[dict], planned_seeds: int | None) -> str:
    """The README's sentence: pooled test successes per preset with intervals, the effects, the CPU.
    ``planned_seeds``: the training seeds planned per preset, where the caller knows them."""
    if not rows:
        return "no run has finished yet."
    groups = _by_preset(rows)
    parts = []
    for preset, runs in groups.items():
        k = sum(r["test"]["successes"] for r in runs)
        n = sum(r["test"]["episodes"] for r in runs)
        parts.append(f"`{preset}` {k}/{n}, {_pct(k, n)}")
    minutes = statistics.median(r["train_seconds"] / 60 for r in rows if r.get("train_seconds"))
    done = ", ".join(f"{preset} {len(runs)}" for preset, runs in groups.items())
    planned = f", of {planned_seeds} per preset" if planned_seeds else " per preset"
    text = (f"Training runs finished{planned}: {done}. Pooled over them, on the "
            f"test seeds: {'; '.join(parts)} (Wilson 95%). Trained on {_precision(rows)}, median "
            f"{minutes:.0f} minutes per run.")
    found = effects(rows)[1]
    for e in found:
        b = e["bootstrap"]
        verdict = _verdict(b, e["t"], len(e["seeds"]), e["seeds_needed"], e["detectable"])
        text += (f" {e['preset']} − act: {100 * b.estimate:+.0f} points (paired bootstrap 95%: "
                 f"{100 * b.low:+.0f} to {100 * b.high:+.0f}, {len(e['seeds'])} seed{'s' * (len(e['seeds']) != 1)}), "
                 f"{verdict}.")
    return text


def _verdict(boot, t_seeds, n_seeds: int, seeds_needed: int | None = None, detectable: float | None = None) -> str:
    """Whether an effect is resolved: both the paired bootstrap and the t interval over seeds exclude 0.

    One training seed is never a verdict: its interval holds the rollouts' noise only, not the spread
    between training runs, which the study exists to measure. At a handful of seeds the bootstrap's
    resampling of the seeds under-covers (n seeds have only C(2n-1, n) distinct resamples, 10 at
    n = 3, and no small-sample widening), so the t interval over the per-seed differences must agree.
    An unresolved effect gets its power: the effect the ``n_seeds`` would detect (``detectable``, a
    fraction) and the seeds the observed effect would need (``seeds_needed``).
    """
    if n_seeds < 2:
        return "not judged: one training seed (its interval is rollout noise only)"
    need = f"; {n_seeds} seeds detect ±{100 * detectable:.0f} points at 80% power" if detectable is not None else ""
    need += f"; ~{seeds_needed} seeds for this effect" if seeds_needed else ""
    if boot.resolved and t_seeds is not None and t_seeds.resolved and (boot.low > 0) == (t_seeds.low > 0):
        return "resolved"
    if boot.resolved:
        return "not resolved: the bootstrap excludes 0, the t interval over seeds does not" + need
    return "not resolved" + need


def replace_block(text: str, name: str, content: str) -> str:
    """``text`` with what lies between ``<!-- name -->`` and ``<!-- /name -->`` replaced by ``content``."""
    start, end = f"<!-- {name} -->", f"<!-- /{name} -->"
    if text.count(start) != 1 or text.count(end) != 1:
        raise ValueError(f"expected one {start} ... {end} block; found {text.count(start)} and {text.count(end)}")
    head, rest = text.split(start)
    _, tail = rest.split(end)
    return f"{head}{start}\n{content.strip()}\n{end}{tail}"


def write_block(path: Path, name: str, content: str) -> None:
    """Replace the ``name`` block of the page at ``path`` with ``content``, atomically."""
    atomic_write_text(path, replace_block(path.read_text(), name, content))
