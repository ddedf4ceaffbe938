"""Statistics for closed-loop success rates: exact tests, paired intervals over training seeds, power.

A policy's success rate varies for two reasons: the rollouts (the initial states drawn) and the
training run (its seed and demonstrations). An interval for the difference between two recipes
must hold both. The functions here take per-rollout outcomes, so that rollouts on the same seeds
pair, and runs that share a training seed (the same demonstrations) pair too.

- exact tests for small counts: :func:`fisher_exact` (two independent proportions),
  :func:`mcnemar_exact` (paired rollouts), :func:`binomial_test` (one proportion);
- :func:`paired_bootstrap`: a two-level bootstrap of the difference in pooled success rate,
  resampling training seeds and then rollout seeds, each paired between the two recipes;
- :func:`seed_t_interval`: the t interval of the per-seed differences (the seeds as the unit);
- :func:`t_power`, :func:`seeds_needed`, :func:`detectable_effect`: the power of the t test over
  training seeds, the seeds an effect of a given size needs, and the smallest effect a given number
  of seeds resolves.

Outcomes are given as ``{training_seed: {rollout_seed: success}}``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["Effect", "binomial_test", "detectable_effect", "fisher_exact", "mcnemar_exact", "paired_bootstrap",
           "seed_t_interval", "seeds_needed", "t_power", "wilson_interval"]

Outcomes = Mapping[int, Mapping[int, bool]]


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a binomial proportion (good at small ``n`` and near 0 or 1)."""
    if n == 0:
        return float("nan"), float("nan")
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def fisher_exact(k1: int, n1: int, k2: int, n2: int) -> float:
    """Two-sided Fisher exact p for ``k1/n1`` against ``k2/n2`` (independent samples)."""
    from scipy.stats import fisher_exact as _fisher  # optional: the analysis extra

    _check_counts(k1, n1)
    _check_counts(k2, n2)
    return float(_fisher([[k1, n1 - k1], [k2, n2 - k2]], alternative="two-sided").pvalue)


def mcnemar_exact(a: Sequence[bool], b: Sequence[bool]) -> tuple[float, int, int]:
    """Exact (binomial) McNemar test on paired outcomes: ``(p, a_only, b_only)``.

    ``a[i]`` and ``b[i]`` are two policies' outcomes on the same rollout seed. Only the discordant
    pairs carry information; under the null each is equally likely to go either way.
    """
    if len(a) != len(b):
        raise ValueError(f"paired outcomes need equal lengths; got {len(a)} and {len(b)}")
    a_only = sum(bool(x) and not bool(y) for x, y in zip(a, b))
    b_only = sum(bool(y) and not bool(x) for x, y in zip(a, b))
    p = binomial_test(a_only, a_only + b_only, 0.5) if a_only + b_only else 1.0
    return p, a_only, b_only


def binomial_test(k: int, n: int, p: float) -> float:
    """Two-sided exact binomial p of ``k`` successes in ``n`` against rate ``p``."""
    from scipy.stats import binomtest  # optional: the analysis extra

    _check_counts(k, n)
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"p must be in [0, 1]; got {p!r}")
    return float(binomtest(k, n, p).pvalue)


@dataclass(frozen=True)
class Effect:
    """A difference in success rate (``b - a``) with its 95% interval and how it was computed."""

    estimate: float
    low: float
    high: float
    method: str

    @property
    def resolved(self) -> bool:
        """Whether the interval excludes 0."""
        return self.low > 0 or self.high < 0


def _paired_arrays(a: Outcomes, b: Outcomes) -> tuple[list[int], list[int], np.ndarray, np.ndarray]:
    """The shared training seeds and rollout seeds, and ``(seeds, rollouts)`` outcome arrays of each."""
    seeds = sorted(set(a) & set(b))
    if not seeds:
        raise ValueError(f"no training seed in common: {sorted(a)} against {sorted(b)}")
    rollouts = sorted(set.intersection(*(set(a[s]) & set(b[s]) for s in seeds)))
    if not rollouts:
        raise ValueError("no rollout seed that every paired run evaluated")
    xa = np.array([[bool(a[s][r]) for r in rollouts] for s in seeds], dtype=float)
    xb = np.array([[bool(b[s][r]) for r in rollouts] for s in seeds], dtype=float)
    return seeds, rollouts, xa, xb


def paired_bootstrap(a: Outcomes, b: Outcomes, draws: int = 20_000, seed: int = 0) -> Effect:
    """95% percentile interval of ``rate(b) - rate(a)`` from a two-level paired bootstrap.

    Each draw resamples the training seeds with replacement, then, for each drawn seed, the
    rollout seeds with replacement; the same draws index both recipes, so the pairing by training
    seed (shared demonstrations) and by rollout seed (shared initial state) is kept. Only seeds and
    rollouts that both recipes have are used.
    """
    _, _, xa, xb = _paired_arrays(a, b)
    d = xb - xa  # (seeds, rollouts)
    rng = np.random.default_rng(seed)
    n_s, n_r = d.shape
    si = rng.integers(0, n_s, size=(draws, n_s))
    ri = rng.integers(0, n_r, size=(draws, n_s, n_r))
    stats = d[si[..., None], ri].mean(axis=(1, 2))
    lo, hi = np.quantile(stats, [0.025, 0.975])
    return Effect(float(d.mean()), float(lo), float(hi), f"paired bootstrap over {n_s} training seeds, then "
                  f"{n_r} rollout seeds ({draws} draws)")


def seed_t_interval(a: Outcomes, b: Outcomes) -> Effect:
    """95% t interval of the mean per-seed difference ``rate_k(b) - rate_k(a)`` (seeds as the unit).

    Each seed's rate already carries its rollout noise, so the spread of the per-seed differences
    holds both sources of variance. Needs two or more seeds.
    """
    from scipy.stats import t  # optional: the analysis extra

    _, _, xa, xb = _paired_arrays(a, b)
    diffs = xb.mean(axis=1) - xa.mean(axis=1)
    n = len(diffs)
    if n < 2:
        raise ValueError(f"a t interval over seeds needs two or more seeds; got {n}")
    half = t.ppf(0.975, n - 1) * diffs.std(ddof=1) / math.sqrt(n)
    mean = float(diffs.mean())
    return Effect(mean, mean - half, mean + half, f"t interval over {n} training seeds (df {n - 1})")


def per_seed_differences(a: Outcomes, b: Outcomes) -> dict[int, float]:
    """``rate_k(b) - rate_k(a)`` for every shared training seed ``k``, on their shared rollouts."""
    seeds, _, xa, xb = _paired_arrays(a, b)
    return {s: float(d) for s, d in zip(seeds, xb.mean(axis=1) - xa.mean(axis=1))}


def t_power(effect: float, sd: float, n_seeds: int, alpha: float = 0.05) -> float:
    """Power of the two-sided one-sample t test at ``alpha`` on ``n_seeds`` per-seed differences with
    standard deviation ``sd``, when their mean is ``effect`` (the noncentral t distribution). The t test
    over seeds is the one a verdict needs (:func:`seed_t_interval`), so its power, not the normal
    approximation's, says what a handful of seeds can resolve."""
    from scipy.stats import nct
    from scipy.stats import t as student_t  # optional: the analysis extra

    if sd < 0:
        raise ValueError(f"sd must be >= 0; got {sd!r}")
    if not isinstance(n_seeds, (int, np.integer)) or n_seeds < 2:
        raise ValueError(f"n_seeds must be an int >= 2; got {n_seeds!r}")
    if sd == 0:
        return 1.0 if effect != 0 else alpha
    df = n_seeds - 1
    crit = student_t.ppf(1 - alpha / 2, df)
    nc = abs(effect) * math.sqrt(n_seeds) / sd
    # the lower tail P(T < -crit) as the upper tail at -nc: scipy's nct.cdf gives NaN far in that tail
    # (for example at df = 1, nc = 8), where nct.sf stays finite
    return float(nct.sf(crit, df, nc) + nct.sf(crit, df, -nc))


def seeds_needed(sd: float, effect: float, power: float = 0.8, alpha: float = 0.05) -> int | None:
    """The fewest training seeds (at least 2) whose t test over seeds (:func:`t_power`) detects
    ``effect`` with ``power``, given the standard deviation ``sd`` of the per-seed differences.
    ``None`` when the effect is 0 (no number of seeds resolves it)."""
    from scipy.stats import norm  # optional: the analysis extra

    if sd < 0:
        raise ValueError(f"sd must be >= 0; got {sd!r}")
    if effect == 0:
        return None
    # the normal approximation is a little low; the t test's power settles it from there
    n = max(2, math.ceil(((norm.ppf(1 - alpha / 2) + norm.ppf(power)) * sd / abs(effect)) ** 2))
    while t_power(effect, sd, n, alpha) < power:
        n += 1
    while n > 2 and t_power(effect, sd, n - 1, alpha) >= power:
        n -= 1
    return n


def detectable_effect(sd: float, n_seeds: int, power: float = 0.8, alpha: float = 0.05) -> float:
    """The smallest effect (in the units of ``sd``) that the t test over ``n_seeds`` per-seed
    differences with standard deviation ``sd`` detects with ``power`` (:func:`t_power`): the inverse
    of :func:`seeds_needed`. It says what a study that did not resolve its effect could have
    resolved, which is more use than the seeds a near-zero effect would need."""
    from scipy.optimize import brentq  # optional: the analysis extra

    t_power(0.0, sd, n_seeds, alpha)  # checks sd and n_seeds
    if sd == 0:
        return 0.0
    high = sd
    while t_power(high, sd, n_seeds, alpha) < power:
        high *= 2
    return float(brentq(lambda d: t_power(d, sd, n_seeds, alpha) - power, 0.0, high, xtol=1e-10 * sd))


def _check_counts(k: int, n: int) -> None:
    if not (isinstance(k, (int, np.integer)) and isinstance(n, (int, np.integer)) and 0 <= k <= n and n > 0):
        raise ValueError(f"need integer counts with 0 <= successes <= n and n > 0; got {k!r} of {n!r}")
