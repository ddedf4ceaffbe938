"""fewt_policy.stats against closed forms and published values."""

import math

import numpy as np
import pytest

from fewt_policy import stats


def test_fisher_exact_matches_the_hypergeometric_closed_form():
    # Fisher's tea tasting table [[3, 1], [1, 3]]: tables at least as extreme have 1, 16, 16, 1 of
    # the C(8, 4) = 70 equally likely arrangements.
    assert stats.fisher_exact(3, 4, 1, 4) == pytest.approx(34 / 70)


def test_fisher_exact_reproduces_the_held_out_rerun():
    # 37/50 on fresh data against the three published runs' 135/150: p = 0.009 (the trust issue).
    assert stats.fisher_exact(37, 50, 135, 150) == pytest.approx(0.009, abs=5e-4)


def test_mcnemar_uses_only_discordant_pairs():
    a = [True] * 10 + [False] * 5 + [True] * 3
    b = [True] * 10 + [True] * 5 + [False] * 0 + [True] * 3
    p, a_only, b_only = stats.mcnemar_exact(a, b)
    assert (a_only, b_only) == (0, 5)
    assert p == pytest.approx(2 * 0.5 ** 5)  # both tails of Binomial(5, 1/2) at 0 and 5
    assert stats.mcnemar_exact([True, False], [True, False])[0] == 1.0
    with pytest.raises(ValueError, match="equal lengths"):
        stats.mcnemar_exact([True], [True, False])


def test_mcnemar_closed_forms_and_scipys_binomial_test():
    def pairs(only_a, only_b, both=3):  # paired outcomes with the given discordant counts
        return [True] * (both + only_a) + [False] * only_b, [True] * both + [False] * only_a + [True] * only_b

    # a 9 : 1 split: 2 * (1 + 10) / 2**10; an even split or no discordant pair: 1
    assert stats.mcnemar_exact(*pairs(9, 1))[0] == pytest.approx(22 / 1024)
    assert stats.mcnemar_exact(*pairs(3, 3))[0] == 1.0 and stats.mcnemar_exact(*pairs(0, 0))[0] == 1.0
    # 2 : 7: 2 * (1 + 9 + 36) / 2**9, and the counts come back in order
    assert stats.mcnemar_exact(*pairs(2, 7)) == (pytest.approx(92 / 512), 2, 7)


def test_binomial_test_closed_form():
    assert stats.binomial_test(0, 5, 0.5) == pytest.approx(0.0625)
    assert stats.binomial_test(3, 3, 0.5) == pytest.approx(0.25)
    with pytest.raises(ValueError, match="0 <= successes <= n"):
        stats.binomial_test(4, 3, 0.5)


def test_wilson_interval_closed_form():
    lo, hi = stats.wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(1.96 ** 2 / (10 + 1.96 ** 2))


def _outcomes(rates_by_seed: dict[int, float], n: int = 100) -> dict[int, dict[int, bool]]:
    """Deterministic outcomes: the first round(rate * n) rollout seeds succeed."""
    return {s: {20_000 + i: i < round(r * n) for i in range(n)} for s, r in rates_by_seed.items()}


def test_seed_t_interval_closed_form():
    a = _outcomes({1: 0.5, 2: 0.5, 3: 0.5})
    b = _outcomes({1: 0.6, 2: 0.7, 3: 0.8})
    e = stats.seed_t_interval(a, b)
    half = 4.302653 * 0.1 / math.sqrt(3)  # t(0.975, df 2) * sd / sqrt(n)
    assert e.estimate == pytest.approx(0.2) and e.low == pytest.approx(0.2 - half, abs=1e-5)
    assert e.high == pytest.approx(0.2 + half, abs=1e-5) and not e.resolved


def test_paired_bootstrap_degenerate_and_paired_cases():
    same = _outcomes({1: 0.6, 2: 0.4})
    e = stats.paired_bootstrap(same, same, draws=500)
    assert (e.estimate, e.low, e.high) == (0.0, 0.0, 0.0)
    e = stats.paired_bootstrap(_outcomes({1: 0.0, 2: 0.0}), _outcomes({1: 1.0, 2: 1.0}), draws=500)
    assert (e.estimate, e.low, e.high) == (1.0, 1.0, 1.0) and e.resolved


def test_paired_bootstrap_widens_with_the_spread_between_seeds():
    # Same pooled difference (+0.1), once constant over seeds and once spread: the spread must show.
    a = _outcomes(dict.fromkeys(range(5), 0.5))
    steady = stats.paired_bootstrap(a, _outcomes(dict.fromkeys(range(5), 0.6)))
    spread = stats.paired_bootstrap(a, _outcomes(dict(enumerate([0.3, 0.9, 0.4, 0.8, 0.6]))))
    assert steady.estimate == pytest.approx(0.1) and spread.estimate == pytest.approx(0.1)
    assert spread.high - spread.low > 2 * (steady.high - steady.low)
    assert steady.resolved and not spread.resolved


def test_paired_bootstrap_pairs_rollouts_by_seed():
    # b succeeds exactly where a does, plus 10 more rollout seeds: every pair moves one way, so the
    # paired interval is much tighter than two independent binomials' would be.
    a = _outcomes({1: 0.5, 2: 0.5, 3: 0.5, 4: 0.5})
    b = _outcomes({1: 0.6, 2: 0.6, 3: 0.6, 4: 0.6})
    e = stats.paired_bootstrap(a, b)
    independent_half = 1.96 * math.sqrt(2 * 0.25 / 400)
    assert e.high - e.low < independent_half


def test_only_shared_seeds_are_compared():
    a = _outcomes({1: 0.5, 2: 0.5})
    b = _outcomes({2: 0.7, 3: 0.9})
    assert stats.per_seed_differences(a, b) == {2: pytest.approx(0.2)}
    with pytest.raises(ValueError, match="no training seed in common"):
        stats.paired_bootstrap(_outcomes({1: 0.5}), _outcomes({2: 0.5}))
    with pytest.raises(ValueError, match="two or more seeds"):
        stats.seed_t_interval(a, b)


def test_t_power_matches_the_published_power_tables():
    # G*Power / Cohen's tables for the two-sided one-sample (paired) t test at alpha 0.05:
    # d = 1 with n = 10 has power 0.803; d = 0.5 with n = 34 has power 0.808.
    assert stats.t_power(0.1, 0.1, 10) == pytest.approx(0.8031, abs=5e-4)
    assert stats.t_power(-0.05, 0.1, 34) == pytest.approx(0.8078, abs=5e-4)
    assert stats.t_power(0.0, 0.1, 5) == pytest.approx(0.05)  # no effect: the test's size
    # finite everywhere, also where scipy's nct.cdf returns NaN (2 seeds, d = 8: noncentrality 11.3)
    powers = [stats.t_power(d, 1.0, n) for n in (2, 3, 11) for d in np.linspace(0, 150, 301)]
    assert np.isfinite(powers).all()
    assert stats.t_power(0.8, 0.1, 2) == pytest.approx(0.6247, abs=1e-3)  # nct.sf there; the lower tail adds 6e-4
    assert stats.detectable_effect(0.1414, 2) > 0  # the case that met the NaN
    with pytest.raises(ValueError, match="n_seeds must be an int >= 2; got 1"):
        stats.t_power(0.1, 0.1, 1)


def test_seeds_needed_from_the_power_tables():
    # the same tables: d = 1 needs 10 seeds (9 give 0.75), d = 0.5 needs 34
    assert stats.seeds_needed(0.1, 0.1) == 10
    assert stats.seeds_needed(0.2, -0.1) == 34
    assert stats.seeds_needed(0.1, 0.0) is None
    # even d = 10 needs 3: at 2 seeds the t test's critical value is 12.7 (1 degree of freedom)
    assert stats.seeds_needed(0.01, 0.1) == 3


def test_detectable_effect_is_the_inverse_of_seeds_needed():
    # d = 1 is detectable at 80% with 10 seeds (power 0.803), so the detectable d is just below 1
    assert 0.95 < stats.detectable_effect(0.1, 10) / 0.1 < 1.0
    for sd, n in [(0.05, 3), (0.1, 5), (0.25, 12)]:
        d = stats.detectable_effect(sd, n)
        assert stats.t_power(d, sd, n) == pytest.approx(0.8, abs=1e-6)
        assert stats.seeds_needed(sd, d * 1.001) == n  # just above the detectable effect: n seeds do
        assert stats.seeds_needed(sd, d * 0.95) > n  # below it: they do not
    with pytest.raises(ValueError, match="n_seeds must be an int >= 2; got 1"):
        stats.detectable_effect(0.1, 1)
    with pytest.raises(ValueError, match="sd must be >= 0"):
        stats.detectable_effect(-0.1, 3)
