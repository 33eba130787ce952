"""Do the data fit the model as stated? Two tests that name bad data as such, not as geometry.

* **Triangle inequality** (before any fit): two ranges of one agent satisfy
  |d_i - d_j| <= |x_i - x_j| + |l_i - l_j|, because |p_i - p_j| = |l_i - l_j| for a rigid frame
  and ||p_i - x_i| - |p_j - x_j|| <= |p_i - p_j| + |x_i - x_j|. A range that breaks it against most
  others by more than the noise allows cannot be explained by any transform: it is an outlier or a
  bookkeeping error, and the rows are named. Each range is tested against ``ANCHORS`` evenly spaced
  others (O(N), so a million-row agent costs no more than its data).
* **Goodness of fit** (after the fit, sigma given): 2 cost = sum((r / sigma)^2) is chi-square with
  N - dof degrees of freedom when sigma is right and the model holds. The test is two-sided at
  ``FIT_LEVEL``: above the chi-square's upper (1 + FIT_LEVEL) / 2 quantile the given sigma is too
  small or the data hold outliers; below its lower (1 - FIT_LEVEL) / 2 quantile the given sigma is
  too large (the region and covariance then overstate the uncertainty as badly). Either way the
  residuals' own sigma is suggested. After a robust refit the inliers are truncated at the outlier
  threshold, which shrinks the statistic, so only the upper side is tested there.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from fglocal.core.findings import Code, Finding
from fglocal.core.problem import RangeProblem

#: Other ranges each range is checked against (evenly spaced over the measurements).
ANCHORS = 32
#: A triangle-inequality excess beyond this many sigma of the pair's noise is a violation.
TRIANGLE_SIGMAS = 6.0
#: Without a given sigma, an excess beyond this fraction of the mean range is a violation.
TRIANGLE_RELATIVE = 0.05
#: A range is inconsistent when it violates the inequality against more than this share of the anchors.
TRIANGLE_SHARE = 0.5
#: With sigma estimated, one pair whose excess is beyond this many times its allowance
#: (TRIANGLE_RELATIVE of the mean range) is inconsistent on its own.
LONE_PAIR_FACTOR = 3.0
#: ... on problems of at most this many ranges: there one wild range moves the fit (12 ranges, one
#: 500 m long: `ok` or `ambiguous` before); on larger ones (a 120 s Plaza window of 500 ranges with
#: one NLOS pair 15-22 m beyond) the fit stands and the share rule above names what most anchors break.
LONE_PAIR_MAX_ROWS = 64
#: The goodness-of-fit test rejects at this level (issue: 99.9 %).
FIT_LEVEL = 0.999
#: Rows named in a message at most.
NAMED_ROWS = 5


@dataclasses.dataclass(frozen=True)
class FitTest:
    """The chi-square goodness-of-fit test of the residuals against the given sigma.

    Attributes:
        statistic: sum((residual / sigma)^2) over the ranges fitted.
        dof: those ranges minus the unknowns.
        p_value: two-sided, 2 min(P(chi-square(dof) >= statistic), P(chi-square(dof) <= statistic)),
            at most 1 (one-sided upper after a robust refit); small = the residuals do not fit sigma.
        rejected: p_value < 1 - FIT_LEVEL.
        suggested_sigma_m: sqrt(SSR / dof), the sigma the residuals themselves suggest [m].
        side: "too_small" (the residuals too large for the given sigma), "too_large" (too small for
            it) or "" when not rejected.
    """

    statistic: float
    dof: int
    p_value: float
    rejected: bool
    suggested_sigma_m: float
    side: str = ""


#: Rows processed at once (bounds the memory of a million-row agent).
CHUNK_ROWS = 32768


def triangle_violations(problem: RangeProblem, sigma_m: float | np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per range: (violates against more than TRIANGLE_SHARE of the anchors, its largest excess [m])."""
    bad, worst, _, _ = _triangle_scan(problem, sigma_m)
    return bad, worst


def _triangle_scan(problem: RangeProblem, sigma_m: float | np.ndarray | None):
    """Per range: (violates against more than TRIANGLE_SHARE of the anchors, its largest excess
    over the violated pairs [m], its largest excess / allowed over every anchor, that anchor's row)."""
    n = problem.num_measurements
    anchors = np.unique(np.linspace(0, n - 1, min(ANCHORS, n)).round().astype(int))
    ref, local, d = problem.ref_position_m, problem.local_position_m, problem.range_m
    sigma = None if sigma_m is None else np.broadcast_to(np.asarray(sigma_m, dtype=float), (n,))
    others = max(len(anchors) - 1, 1)
    bad, worst, ratio, partner = np.zeros(n, bool), np.zeros(n), np.zeros(n), np.zeros(n, int)
    for lo in range(0, n, CHUNK_ROWS):
        rows = slice(lo, min(lo + CHUNK_ROWS, n))
        slack = (np.linalg.norm(ref[rows, None, :] - ref[None, anchors, :], axis=2)
                 + np.linalg.norm(local[rows, None, :] - local[None, anchors, :], axis=2))
        excess = np.abs(d[rows, None] - d[None, anchors]) - slack
        if sigma is not None:
            allowed = TRIANGLE_SIGMAS * np.sqrt(sigma[rows, None] ** 2 + sigma[None, anchors] ** 2)
        else:
            allowed = np.full(excess.shape, TRIANGLE_RELATIVE * float(np.mean(d)))
        broken = (excess > allowed) & (np.arange(lo, rows.stop)[:, None] != anchors[None, :])  # not a range against itself
        bad[rows] = broken.sum(axis=1) > TRIANGLE_SHARE * others
        worst[rows] = np.max(np.where(broken, excess, 0.0), axis=1)
        share = np.where(np.arange(lo, rows.stop)[:, None] != anchors[None, :], excess / allowed, -np.inf)
        partner[rows] = anchors[np.argmax(share, axis=1)]
        ratio[rows] = np.max(share, axis=1)
    return bad, worst, ratio, partner


def consistency_findings(problem: RangeProblem, robust: bool) -> list[Finding]:
    """An INCONSISTENT_RANGES finding naming the worst rows, or nothing. Besides ranges that break
    the inequality against most anchors, one pair that breaks it by more than LONE_PAIR_FACTOR
    times its allowance is impossible too when sigma is estimated, where no fit test follows (one
    of the two is wrong, or the INS drifts; which, the ranges cannot say), on problems of at most
    LONE_PAIR_MAX_ROWS ranges, where one wild range moves the fit. Not with ``robust``,
    whose ranges may hold outliers by design. (With sigma given the chi-square test names such
    data inconsistent and keeps the pose.)"""
    if problem.num_measurements < 3:
        return []
    bad, excess, ratio, partner = _triangle_scan(problem, problem.sigma_m)
    lone_pair = not robust and problem.sigma_m is None and problem.num_measurements <= LONE_PAIR_MAX_ROWS
    if not bad.any() and lone_pair and float(np.max(ratio)) > LONE_PAIR_FACTOR:
        k = int(np.argmax(ratio))
        j = int(partner[k])
        slack = float(np.linalg.norm(problem.ref_position_m[k] - problem.ref_position_m[j]) + np.linalg.norm(problem.local_position_m[k] - problem.local_position_m[j]))
        gap = abs(float(problem.range_m[k] - problem.range_m[j]))
        return [Finding(Code.INCONSISTENT_RANGES,
                        f"the ranges at measurement rows {min(j, k)} and {max(j, k)} (from 0) differ by {gap:.4g} m, but the reference and INS "
                        f"displacements between them allow at most {slack:.4g} m ({float(ratio[k]):.3g} times the noise allowance beyond it): "
                        "|d_i - d_j| > |x_i - x_j| + |l_i - l_j|, so no rigid transform can explain both; repair or drop one of them, or solve with --robust "
                        "(or, if the INS drifts over the run, with --ins-drift)")]
    if not bad.any():
        return []
    rows = np.flatnonzero(bad)
    worst = rows[np.argsort(-excess[rows])][:NAMED_ROWS]
    named = ", ".join(str(int(k)) for k in sorted(worst)) + (f" and {len(rows) - len(worst)} more" if len(rows) > len(worst) else "")
    fix = "repair or drop those rows" + ("" if robust else ", or solve with --robust")
    return [Finding(Code.INCONSISTENT_RANGES,
                    f"{len(rows)} range(s) (measurement rows from 0: {named}) break the triangle inequality against the reference and INS "
                    f"displacements by up to {float(excess[worst].max()):.3g} m: |d_i - d_j| > |x_i - x_j| + |l_i - l_j| beyond the noise, so no "
                    f"transform can explain them; {fix}")]


def fit_test(residuals_m: np.ndarray, sigma_m: np.ndarray, dof: int, two_sided: bool = True) -> FitTest | None:
    """The chi-square test of ``residuals_m`` against ``sigma_m`` with N - ``dof`` degrees of freedom
    (None without redundancy); ``two_sided`` False tests only the upper side (a robust refit)."""
    from scipy import special  # scipy.stats.chi2's own functions, without their per-call overhead

    redundancy = len(residuals_m) - dof
    if redundancy <= 0:
        return None
    statistic = float(np.sum((residuals_m / sigma_m) ** 2))
    upper = float(special.chdtrc(redundancy, statistic))
    lower = float(special.chdtr(redundancy, statistic)) if two_sided else 1.0
    p_value = min(1.0, 2.0 * min(upper, lower)) if two_sided else upper
    rejected = p_value < 1.0 - FIT_LEVEL
    side = "" if not rejected else ("too_small" if upper <= lower else "too_large")
    return FitTest(statistic, redundancy, p_value, rejected, float(np.sqrt(np.sum(residuals_m**2) / redundancy)), side)


def fit_finding(test: FitTest, sigma_m: float, robust: bool) -> Finding:
    level = f"rejected at {FIT_LEVEL:.1%}, two-sided" if test.side else f"rejected at {FIT_LEVEL:.1%}"
    head = f"chi-square {test.statistic:.4g} on {test.dof} dof (p = {test.p_value:.2g}, {level})"
    if test.side == "too_large":
        return Finding(Code.FIT_REJECTED,
                       f"the residuals are far smaller than the given sigma: {head}; the given sigma ({sigma_m:.3g} m) looks too large, "
                       f"so the covariance and the region overstate the uncertainty; the residuals suggest sigma = {test.suggested_sigma_m:.3g} m")
    hint = "" if robust else " (try --robust)"
    return Finding(Code.FIT_REJECTED,
                   f"the residuals do not fit the given sigma: {head}; the given sigma ({sigma_m:.3g} m) looks too small, or the data contain outliers{hint}; "
                   f"the residuals suggest sigma = {test.suggested_sigma_m:.3g} m, so the covariance understates the uncertainty")


#: With sigma estimated, a network range whose residual is beyond this many robust sigmas of all
#: the joint residuals (1.4826 MAD) is inconsistent with the others.
LINK_SIGMAS = 6.0


@dataclasses.dataclass(frozen=True)
class LinkFit:
    """A network agent's fit: its own test and the findings it gives.

    Attributes:
        test: the chi-square test of the agent's ranges at the joint estimate (sigma given), or None.
        findings: FIT_REJECTED naming the worst ranges, or nothing.
    """

    test: FitTest | None
    findings: tuple[Finding, ...]


def link_fit(residuals_m: np.ndarray, sigma_m: np.ndarray | None, labels: list[str], rows: np.ndarray, joint: FitTest | None,
             robust_sigma_m: float | None, dof: int = 6) -> LinkFit:
    """The fit test of one network agent, as a single agent's (:func:`fit_test`), at the joint estimate.

    Sigma given: the chi-square of the agent's own ranges (``residuals_m`` over ``sigma_m``) with
    ``dof`` unknowns, upper side only (a link's residual is shared with the pose at its other end,
    so N - 6 overstates the degrees of freedom and the lower side would false-alarm), and the
    ``joint`` two-sided test over every range of the graph (N - 6 K exactly), whose lower side
    (sigma too large) applies to every agent. Sigma estimated: the ranges whose residual exceeds
    LINK_SIGMAS times ``robust_sigma_m``. ``labels`` name each range's other end, ``rows`` its row
    of the links table."""
    if len(residuals_m) == 0:
        return LinkFit(None, ())
    hint = "repair or drop those ranges, or solve the network with --robust (its outliers flagged and left out)"
    if sigma_m is not None:
        z = np.abs(residuals_m) / sigma_m
        own = fit_test(residuals_m, sigma_m, dof, two_sided=False)
        if joint is not None and joint.rejected and joint.side == "too_large":
            return LinkFit(own, (fit_finding(joint, float(np.mean(sigma_m)), True),))
        if own is None or not own.rejected:
            return LinkFit(own, ())
        head = (f"the residuals do not fit the given sigma: chi-square {own.statistic:.4g} on {own.dof} dof (p = {own.p_value:.2g}, rejected at "
                f"{FIT_LEVEL:.1%}); the given sigma ({float(np.mean(sigma_m)):.3g} m) looks too small, or ranges are wrong; the residuals suggest "
                f"sigma = {own.suggested_sigma_m:.3g} m")
    else:
        own = None
        if robust_sigma_m is None or robust_sigma_m <= 0.0:
            return LinkFit(None, ())
        z = np.abs(residuals_m) / robust_sigma_m
        if not np.any(z > LINK_SIGMAS):
            return LinkFit(None, ())
        head = (f"{int(np.sum(z > LINK_SIGMAS))} range(s) do not fit the others: residuals beyond {LINK_SIGMAS:g} times the residuals' own "
                f"robust sigma ({robust_sigma_m:.3g} m, 1.4826 MAD of every range in the graph)")
    worst = np.argsort(-z)[:NAMED_ROWS]
    named = ", ".join(f"row {int(rows[k])} to {labels[k]} ({float(residuals_m[k]):+.3g} m)" for k in worst if z[k] > 3.0)
    return LinkFit(own, (Finding(Code.FIT_REJECTED, f"{head}; worst: {named or 'none beyond 3 sigma, the excess is spread'}; {hint}"),))
