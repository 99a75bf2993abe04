"""Aggregate statistics against values worked out by hand, and the bootstrap's behaviour."""

import warnings

import numpy as np
import pytest
import scipy.stats

from harness import stats


def test_iqm_is_the_mean_of_the_middle_half():
    # 8 values: drop the lowest 2 and highest 2, mean of 3, 4, 5, 6.
    assert stats.iqm(np.array([1.0, 2, 3, 4, 5, 6, 7, 80])) == pytest.approx(4.5)
    # 5 values: int(0.25 * 5) = 1 cut from each end, mean of 1, 2, 3; the outlier 100 has no say.
    assert stats.iqm(np.array([100.0, 0, 2, 1, 3])) == pytest.approx(2.0)


def test_welch_z_is_the_mean_difference_over_the_combined_standard_error():
    # 3 - 1 = 2 over sqrt(4/4 + 9/9) = sqrt(2).
    assert stats.welch_z(3.0, 2.0, 4, 1.0, 3.0, 9) == pytest.approx(2 / np.sqrt(2))
    assert stats.welch_z(1.0, 3.0, 9, 3.0, 2.0, 4) == pytest.approx(-2 / np.sqrt(2))
    # No spread to compare against: a single published seed, a missing std, or no spread at all.
    assert np.isnan(stats.welch_z(3.0, 2.0, 4, 1.0, 3.0, 1))
    assert np.isnan(stats.welch_z(3.0, 2.0, 4, 1.0, float("nan"), 5))
    assert np.isnan(stats.welch_z(3.0, 0.0, 4, 1.0, 0.0, 5))


def test_iqm_works_along_an_axis():
    x = np.array([[1.0, 2, 3, 4], [10, 20, 30, 40]])
    assert stats.iqm(x, axis=-1) == pytest.approx([2.5, 25.0])


def test_optimality_gap_ignores_scores_above_one():
    # max(0, 1 - x): 0.5, 0 (1.2 is above the target), 0.1 -> mean 0.2
    assert stats.optimality_gap(np.array([0.5, 1.2, 0.9])) == pytest.approx(0.2)


def test_probability_of_improvement_by_hand():
    # Task 1: x = [1, 2], y = [1, 0]. Pairs: (1,1) tie = 1/2, (1,0) = 1, (2,1) = 1, (2,0) = 1 -> 3.5 / 4.
    # Task 2: x = [0], y = [1, 2]: x never wins -> 0.   Average over tasks: (0.875 + 0) / 2.
    x = [np.array([1.0, 2.0]), np.array([0.0])]
    y = [np.array([1.0, 0.0]), np.array([1.0, 2.0])]
    assert stats.probability_of_improvement(x, y) == pytest.approx(0.4375)
    # Swapping the agents gives the complement on every task, so on the average too.
    assert stats.probability_of_improvement(y, x) == pytest.approx(1 - 0.4375)


def test_probability_of_improvement_ci_brackets_the_point():
    rng = np.random.default_rng(0)
    x = [rng.normal(0.6, 0.1, 5), rng.normal(0.5, 0.1, 5)]
    y = [rng.normal(0.4, 0.1, 5), rng.normal(0.5, 0.1, 5)]
    p, lo, hi = stats.probability_of_improvement_ci(x, y)
    assert p == pytest.approx(stats.probability_of_improvement(x, y))
    assert 0 <= lo < p < hi <= 1
    # P(B > A) is 1 - P(A > B), and so is its interval, mirrored.
    q, qlo, qhi = stats.probability_of_improvement_ci(y, x)
    assert (q, qlo, qhi) == pytest.approx((1 - p, 1 - hi, 1 - lo), abs=1e-5)


def test_with_one_run_a_side_the_improvement_interval_is_wilsons_for_one_trial():
    # One run against one is one Bernoulli trial, and the variance is then theta (1 - theta): the
    # score interval for a win is Wilson's, [1 / (1 + z^2), 1].
    p, lo, hi = stats.probability_of_improvement_ci([np.array([2.0])], [np.array([1.0])])
    z = 1.959964
    assert (p, lo, hi) == pytest.approx((1.0, 1 / (1 + z ** 2), 1.0), abs=1e-5)


def test_the_improvement_interval_covers_where_the_bootstrap_collapses():
    """5 seeds a side, normal scores d standard deviations apart, so P(X > Y) = Phi(d / sqrt 2). The
    percentile bootstrap (rliable's) is [1, 1] whenever the runs do not overlap; the score interval
    keeps near 95%, on one task and on three that differ."""
    rng = np.random.default_rng(0)
    for shifts in ([0.0], [1.0], [2.0], [3.0], [0.0, 3.0, 5.0]):
        truth = float(np.mean(scipy.stats.norm.cdf(np.array(shifts) / np.sqrt(2))))
        trials, covered, boot_covered = 1000, 0, 0
        for _ in range(trials):
            x = [rng.normal(d, 1.0, 5) for d in shifts]
            y = [rng.normal(0.0, 1.0, 5) for _ in shifts]
            _, lo, hi = stats.probability_of_improvement_ci(x, y)
            covered += lo <= truth <= hi
            if shifts == [3.0]:
                xs, ys = stats.stratified_resample(x, rng, 500), stats.stratified_resample(y, rng, 500)
                boot = np.mean([stats._p_greater(a, b) for a, b in zip(xs, ys)], axis=0)
                blo, bhi = stats.percentile_interval(boot)
                boot_covered += blo <= truth <= bhi
        assert covered / trials >= 0.93, (shifts, covered / trials)
        if shifts == [3.0]:
            assert boot_covered / trials < 0.5


def test_performance_profile_by_hand():
    # Task A runs [0.2, 0.6], task B runs [0.9]. Fraction above tau per task, averaged over tasks:
    #   tau 0.1: A 1, B 1 -> 1;  tau 0.5: A 1/2, B 1 -> 0.75;  tau 0.95: A 0, B 0 -> 0.
    scores = [np.array([0.2, 0.6]), np.array([0.9])]
    point, lo, hi = stats.performance_profile(scores, np.array([0.1, 0.5, 0.95]), np.random.default_rng(0), reps=200)
    assert point == pytest.approx([1.0, 0.75, 0.0])
    assert np.all(lo <= point + 1e-12) and np.all(point <= hi + 1e-12)


def test_stratified_bootstrap_resamples_within_tasks():
    # Task A is all 0, task B all 1: whatever is drawn *within* each task, the pooled IQM (of
    # 0, 0, 1, 1, 1: the middle three after cutting one from each end, 0, 1, 1) stays 2/3.
    # A bootstrap that mixed tasks would move it.
    scores = [np.zeros(2), np.ones(3)]
    point, lo, hi = stats.stratified_ci(scores, stats.aggregate_iqm, np.random.default_rng(0), reps=500)
    assert (point, lo, hi) == pytest.approx((2 / 3, 2 / 3, 2 / 3))


# Three tasks with 2, 3 and 3 runs: per-task means 0.2, 0.5, 0.9.
UNEVEN = [np.array([0.1, 0.3]), np.array([0.4, 0.5, 0.6]), np.array([0.9, 0.9, 0.9])]


def test_mean_and_median_across_tasks_are_of_per_task_means_as_rliable_defines_them():
    assert stats.aggregate_mean(UNEVEN) == pytest.approx((0.2 + 0.5 + 0.9) / 3)
    assert stats.aggregate_median(UNEVEN) == pytest.approx(0.5)
    # Pooling the 8 runs would give another mean (4.6 / 8) and another median (0.55).
    assert stats.aggregate_mean(UNEVEN) != pytest.approx(4.6 / 8)
    assert stats.aggregate_median(UNEVEN) != pytest.approx(0.55)


def test_iqm_and_optimality_gap_across_tasks_pool_every_run():
    # The 8 runs sorted: .1 .3 .4 .5 .6 .9 .9 .9; int(0.25 * 8) = 2 cut from each end: .4 .5 .6 .9.
    assert stats.aggregate_iqm(UNEVEN) == pytest.approx((0.4 + 0.5 + 0.6 + 0.9) / 4)
    # 1 - x summed over runs: .9 + .7 + .6 + .5 + .4 + .1 * 3 = 3.4, over 8 runs.
    assert stats.aggregate_optimality_gap(UNEVEN) == pytest.approx(3.4 / 8)


def test_aggregates_take_bootstrap_resamples_in_one_call():
    reps = [np.tile(t, (4, 1)) for t in UNEVEN]  # four identical resamples
    for fn in stats.AGGREGATES.values():
        assert fn(reps) == pytest.approx([fn(UNEVEN)] * 4)


def test_stratified_bootstrap_is_deterministic_under_a_seed():
    rng = np.random.default_rng(3)
    scores = [rng.uniform(size=5), rng.uniform(size=4), rng.uniform(size=5)]
    a = stats.stratified_ci(scores, stats.aggregate_iqm, np.random.default_rng(7), reps=300)
    b = stats.stratified_ci(scores, stats.aggregate_iqm, np.random.default_rng(7), reps=300)
    c = stats.stratified_ci(scores, stats.aggregate_iqm, np.random.default_rng(8), reps=300)
    assert a == b
    assert a[0] == c[0] and a[1:] != c[1:]
    assert a[0] == pytest.approx(stats.iqm(np.concatenate(scores)))


def test_bootstrap_ci_covers_the_true_mean_at_about_the_nominal_rate():
    data_rng, boot_rng = np.random.default_rng(0), np.random.default_rng(1)
    trials, covered = 200, 0
    for _ in range(trials):
        x = data_rng.normal(5.0, 2.0, size=30)
        lo, hi = stats.bootstrap_ci(x, stats.mean, boot_rng, reps=1000)
        covered += lo <= 5.0 <= hi
    assert 0.88 <= covered / trials <= 0.99


def test_a_5_seed_iqm_bootstrap_interval_undercovers_as_the_report_says():
    """The report's per-task IQM intervals say "about 0.9, not 0.95" at 5 seeds: this is that number."""
    data_rng, boot_rng = np.random.default_rng(0), np.random.default_rng(1)
    trials, covered = 1000, 0
    for _ in range(trials):
        lo, hi = stats.bootstrap_ci(data_rng.normal(0.0, 1.0, size=5), stats.iqm, boot_rng, reps=1000)
        covered += lo <= 0.0 <= hi  # a symmetric distribution's interquartile mean is its centre
    assert 0.86 <= covered / trials <= 0.93


def test_5_seed_aggregate_intervals_undercover_as_the_report_says():
    """The report's aggregates say the mean's interval covers about 0.89 and the median's 0.86 at
    5 tasks x 5 seeds: these are those numbers, on tasks of different means and spreads."""
    means, spreads = np.array([0.2, 0.35, 0.5, 0.6, 0.8]), np.array([0.05, 0.1, 0.15, 0.1, 0.2])
    for aggregate, truth, low, high in ((stats.aggregate_mean, means.mean(), 0.86, 0.92),
                                        (stats.aggregate_median, np.median(means), 0.83, 0.90)):
        data_rng, boot_rng = np.random.default_rng(0), np.random.default_rng(1)
        trials, covered = 1000, 0
        for _ in range(trials):
            scores = [data_rng.normal(m, sd, size=5) for m, sd in zip(means, spreads)]
            _, lo, hi = stats.stratified_ci(scores, aggregate, boot_rng, reps=1000)
            covered += lo <= truth <= hi
        assert low <= covered / trials <= high


def test_the_welch_interval_keeps_its_coverage_with_5_seeds_a_side_and_unequal_spreads():
    rng = np.random.default_rng(0)
    trials, covered = 2000, 0
    for _ in range(trials):
        lo, hi = stats.welch_interval(rng.normal(3.0, 1.0, size=5), rng.normal(1.0, 4.0, size=5))
        covered += lo <= 2.0 <= hi
    assert 0.93 <= covered / trials <= 0.97
    assert np.isnan(stats.welch_interval(np.array([1.0]), np.array([1.0, 2.0]))).all()


def test_the_paired_interval_by_hand_and_its_coverage_where_seeds_move_together():
    # Differences 2, 3, 4: mean 3, std 1, so 3 ± t(0.975, 2) / sqrt(3).
    lo, hi = stats.paired_interval(np.array([3.0, 5.0, 7.0]), np.array([1.0, 2.0, 4.0 - 1.0]))
    half = scipy.stats.t.ppf(0.975, 2) / np.sqrt(3)
    assert (lo, hi) == pytest.approx((3 - half, 3 + half))
    assert np.isnan(stats.paired_interval(np.array([1.0]), np.array([0.0]))).all()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # scipy warns of precision loss on differences without spread
        same = np.array([0.152, 0.152, 0.152])
        assert stats.paired_interval(same, same.copy()) == (0.0, 0.0)
    # 5 seeds whose two runs correlate at 0.8, means 1 apart: it covers at its level, and is narrower
    # than Welch's, which ignores the pairing.
    rng = np.random.default_rng(0)
    cov = [[1.0, 0.8], [0.8, 1.0]]
    trials, covered, paired_width, welch_width = 2000, 0, 0.0, 0.0
    for _ in range(trials):
        a, b = rng.multivariate_normal([1.0, 0.0], cov, size=5).T
        lo, hi = stats.paired_interval(a, b)
        covered += lo <= 1.0 <= hi
        paired_width += hi - lo
        wlo, whi = stats.welch_interval(a, b)
        welch_width += whi - wlo
    assert 0.93 <= covered / trials <= 0.97
    assert paired_width < 0.7 * welch_width


def test_the_improvement_interval_undercovers_somewhat_where_one_spread_is_ten_times_the_other():
    """The report says so: N(1, 0.3) against N(0, 3), 5 runs a side, covers about 0.88."""
    rng = np.random.default_rng(1)
    truth = float(scipy.stats.norm.cdf(1.0 / np.hypot(0.3, 3.0)))  # X - Y ~ N(1, 0.3² + 3²)
    trials, covered = 2000, 0
    for _ in range(trials):
        _, lo, hi = stats.probability_of_improvement_ci([rng.normal(1.0, 0.3, 5)], [rng.normal(0.0, 3.0, 5)])
        covered += lo <= truth <= hi
    assert 0.85 <= covered / trials <= 0.92


def test_the_paired_interval_is_too_narrow_where_one_arm_fails_now_and_then():
    """The report says so. Seeds share a large effect (std 50); arm A is 20 higher, but one seed in
    five fails in A alone (return about 10). Five seeds often hold no failure, and then the paired
    interval sits tight around +20, far from the true mean difference; Welch's, wider, covers more."""
    rng = np.random.default_rng(0)
    truth = 0.8 * 20 + 0.2 * (10 - 300)
    trials, paired, welch = 2000, 0, 0
    for _ in range(trials):
        seed_effect = rng.normal(300, 50, 5)
        a, b = seed_effect + 20 + rng.normal(0, 20, 5), seed_effect + rng.normal(0, 20, 5)
        a = np.where(rng.random(5) < 0.2, rng.normal(10, 5, 5), a)
        lo, hi = stats.paired_interval(a, b)
        paired += lo <= truth <= hi
        lo, hi = stats.welch_interval(a, b)
        welch += lo <= truth <= hi
    assert 0.62 <= paired / trials <= 0.75 and 0.85 <= welch / trials <= 0.93
