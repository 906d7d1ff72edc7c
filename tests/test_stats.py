"""pgjax.runner.stats against rliable (the test extra): point estimates equal exactly; the percentile
bootstrap's interval endpoints agree within Monte-Carlo error; the intervals are a function of
(scores, reps, seed) alone. Each check is also run once against a planted defect, to show it can fail.
Without rliable installed the comparisons skip and the determinism checks still run."""
import warnings

import numpy as np
import pytest

from pgjax.runner import stats

try:
    from rliable import library as rly
    from rliable import metrics as rlm
except ImportError:   # rliable is in the test extra only; pgjax itself never imports it
    rly = rlm = None

needs_rliable = pytest.mark.skipif(rly is None, reason="rliable not installed (pip install -e '.[test]')")

REPS = 20000
SCORES = np.random.default_rng(3).lognormal(4.0, 0.8, size=24)   # skewed: the trim fraction matters
TASKS = np.random.default_rng(4).normal(50.0, 20.0, size=(7, 3))  # runs × tasks


def _rliable(x, reps, seed, confidence=0.95):
    """rliable's point estimates ``[3]`` and percentile intervals ``[2, 3]`` of the scores of one task."""
    # rliable's aggregate_median is the median over tasks of per-task means; over the seeds of one task
    # the median is the plain one
    agg = lambda s: np.array([rlm.aggregate_mean(s), np.median(s), rlm.aggregate_iqm(s)])
    saved = np.random.get_state()   # rliable's StratifiedBootstrap draws from the global RNG
    try:
        np.random.seed(seed)
        with warnings.catch_warnings():   # arch deprecates the RandomState rliable passes it
            warnings.simplefilter("ignore", FutureWarning)
            point, ci = rly.get_interval_estimates({"x": np.asarray(x, float).reshape(-1, 1)}, agg,
                                                   method="percentile", reps=reps,
                                                   confidence_interval_size=confidence,
                                                   random_state=np.random.RandomState(seed))
    finally:
        np.random.set_state(saved)
    return point["x"], ci["x"]


@pytest.fixture(scope="module")
def reference():
    return _rliable(SCORES, REPS, seed=11)


def _point_problems(x=SCORES, tasks=TASKS):
    """Where pgjax's point estimates are not bit-equal to rliable's."""
    ref, _ = _rliable(x, 2, seed=0)
    got = stats.interval_estimates(x, reps=2, seed=0)
    bad = [(k, got[k][0], float(ref[i])) for i, k in enumerate(stats.STATISTICS) if got[k][0] != ref[i]]
    if stats.iqm(x) != rlm.aggregate_iqm(x.reshape(-1, 1)):
        bad.append(("iqm()", stats.iqm(x), rlm.aggregate_iqm(x.reshape(-1, 1))))
    if stats.iqm(tasks) != rlm.aggregate_iqm(tasks):   # IQM pools runs × tasks
        bad.append(("iqm(runs × tasks)", stats.iqm(tasks), rlm.aggregate_iqm(tasks)))
    return bad


def _mc_tolerance(boot, q, sigmas):
    """Half the spread of the order statistics of the ``R`` draws ``boot`` within ``sigmas`` sd of the
    rank of their q-quantile, that sd being the one of the difference of two independent R-draw
    q-quantiles: √2 · √(R q (1-q)) ranks (each rank is Binomial(R, q)). Distribution-free, so right also
    where the bootstrap distribution of a median of few scores is discrete."""
    r = boot.size
    s = np.sort(boot)
    d = sigmas * np.sqrt(2 * r * q * (1 - q))
    return (s[min(r - 1, int(np.ceil(q * r + d)))] - s[max(0, int(np.floor(q * r - d)))]) / 2


def _interval_problems(reference, confidence=0.95, sigmas=4.0):
    """Endpoints further from rliable's than the Monte-Carlo tolerance of ``sigmas`` sd."""
    _, ci = reference
    got = stats.interval_estimates(SCORES, reps=REPS, seed=5, confidence=confidence)
    boot = stats.bootstrap_statistics(SCORES, REPS, seed=5)
    alpha = (1 - 0.95) / 2
    bad = []
    for i, k in enumerate(stats.STATISTICS):
        for j, q in enumerate((alpha, 1 - alpha)):
            tol = _mc_tolerance(boot[:, i], q, sigmas)
            if not abs(got[k][1 + j] - ci[j, i]) <= tol:
                bad.append((k, ("lo", "hi")[j], got[k][1 + j], float(ci[j, i]), float(tol)))
    return bad


def _determinism_problems(x=SCORES[:6]):
    """The same call twice gives other intervals, draws from or moves NumPy's global RNG, or
    ignores the seed."""
    np.random.seed(0)
    first = stats.interval_estimates(x, reps=500, seed=5)
    np.random.seed(99)                                        # other global draws before the call
    again = stats.interval_estimates(x, reps=500, seed=5)
    bad = []
    if again != first:
        bad.append("the same (scores, reps, seed) gave other intervals")
    if np.random.get_state()[1][0] != np.random.RandomState(99).get_state()[1][0]:
        bad.append("the global NumPy RNG moved")
    if stats.interval_estimates(x, reps=500, seed=6) == first:
        bad.append("another seed gave the same intervals")
    return bad


@needs_rliable
def test_point_estimates_equal_rliables_exactly():
    assert not _point_problems()


@needs_rliable
@pytest.mark.long   # rliable's bootstrap, ≈ 8 s
def test_intervals_agree_with_rliables_within_monte_carlo_error(reference):
    """Both are percentile intervals of R = 20,000 resamples of the same 24 scores with replacement (other
    random streams): each endpoint differs by Monte-Carlo error only; tolerance 4 sd of the difference."""
    assert not _interval_problems(reference)


def test_intervals_are_a_function_of_the_scores_reps_and_seed():
    assert not _determinism_problems()
    x = SCORES[:5]
    est = stats.interval_estimates(x, reps=500, seed=2)
    assert all(est[k][1] <= est[k][0] <= est[k][2] for k in stats.STATISTICS)
    assert stats.interval_estimates(np.r_[x, np.nan, np.inf], reps=500, seed=2) == est   # only finite scores
    assert stats.interval_estimates([np.nan, 2.0])["iqm"] == (2.0, 2.0, 2.0)
    assert all(np.isnan(v) for v in stats.interval_estimates([np.nan])["mean"])


@needs_rliable
def test_the_checks_can_fail(reference, monkeypatch):
    """Planted defects: a wrong trim fraction fails the point and the interval checks; a 90% interval
    where 95% is asked for fails the interval check; an unseeded resampling fails the determinism check."""
    assert not _point_problems() and not _interval_problems(reference)
    with monkeypatch.context() as m:
        m.setattr(stats, "IQM_TRIM", 0.2)
        assert [p[0] for p in _point_problems()] == ["iqm", "iqm()", "iqm(runs × tasks)"]
        assert {p[0] for p in _interval_problems(reference)} == {"iqm"}
    assert _interval_problems(reference, confidence=0.9)
    real = stats.bootstrap_statistics
    with monkeypatch.context() as m:
        m.setattr(stats, "bootstrap_statistics", lambda x, reps, seed: real(x, reps, np.random.randint(1 << 30)))
        assert "the same (scores, reps, seed) gave other intervals" in _determinism_problems()
