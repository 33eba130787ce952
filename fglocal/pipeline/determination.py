"""Is one solution determined well enough to act on? The findings behind the status ``weak``.

A unique minimum is not yet a usable estimate: at low SNR, on short arcs or with a small agent
path, the 95 % region of a waypoint reaches hundreds of metres along a curved valley although the
search found one minimum, and a planner reading ``ok`` would fly on it. So the verdict also asks
how large the region is (issue 21):

* WEAK_REGION: the median waypoint 95 % half-width exceeds WEAK_EXTENT_FRACTION of the median
  range (the message adds when some walk of the exploration ran into a cap, so that the set may
  be larger still; a cap alone is no verdict: a noise-free problem's walks can meet the level cap
  nanometres wide). At that extent the
  range-only likelihood's curvature about the reference dominates and the covariance describes
  nothing. Measured on seeded paper-kind problems (scripts/bench_coverage.py's generator, 12 per
  cell, N = 8-30): the median ratio is 0.7-2.6 at 15-30 dB and 0.01-0.04 at 60 dB; the shipped
  scenarios/plan_good.csv at sigma 5 m is 0.14 (a z half-width of 137 m at 1 km: usable, with its
  region quoted). A mission with a stricter need states it with ``accuracy_m``.
* ACCURACY_NOT_MET: the caller stated the accuracy the mission needs (``SolveParams.accuracy_m``,
  ``--accuracy M``: the 95 % half-width every waypoint must meet, along every world axis) and the
  largest waypoint half-width exceeds it.

The half-widths are the region's (its union of ellipsoids about the best waypoint, every part
included) or, when no region was computed, the linearised ellipsoid's at the same threshold.
The message says what to fly differently, from the geometry.
"""

from __future__ import annotations

import numpy as np
from scipy import special

from fglocal.core.findings import Code, Finding

#: A median waypoint 95 % half-width beyond this fraction of the median range is too large to act on.
WEAK_EXTENT_FRACTION = 0.2
#: The level of the regions whose half-widths are judged (the reported 95 %).
LEVEL = 0.95
#: Fewer ranges than this are named among the remedies.
FEW_RANGES = 12
#: An agent path spanning less than this fraction of the median range is named among the remedies.
SHORT_PATH_FRACTION = 0.3
#: An altitude spread (both agents) below this fraction of the horizontal one is named among the remedies.
LEVEL_FLIGHT_FRACTION = 0.05


def waypoint_half_widths(region, world_sigmas, waypoint_dims: int) -> np.ndarray | None:
    """(N, 3) per waypoint and world axis, the 95 % half-width [m]: the region's when there is one,
    else the linearised ellipsoid's at the same threshold (sqrt(chi2_q) x the world sigma)."""
    if region is not None:
        return np.asarray(region.waypoint_extents_m(), dtype=float)
    if world_sigmas is None:
        return None
    return float(np.sqrt(special.chdtri(waypoint_dims, 1.0 - LEVEL))) * np.asarray(world_sigmas.waypoint_sigma_m, dtype=float)


def remedies(ref_position_m: np.ndarray, local_position_m: np.ndarray, range_m: np.ndarray, half_widths: np.ndarray, heights_known: bool) -> str:
    """What to fly differently, from the geometry: more ranges, a longer agent path, altitude changes."""
    distance = float(np.median(range_m))
    spread = float(np.sqrt(np.mean(np.sum((local_position_m - local_position_m.mean(axis=0)) ** 2, axis=1))))
    out = []
    if len(range_m) < FEW_RANGES:
        out.append(f"more ranges ({len(range_m)} so far)")
    if spread < SHORT_PATH_FRACTION * distance:
        out.append(f"a longer agent path (it spans {spread:.3g} m RMS against ranges of {distance:.3g} m)")
    if not heights_known:
        both = np.vstack([ref_position_m - ref_position_m.mean(axis=0), local_position_m - local_position_m.mean(axis=0)])
        vertical, horizontal = float(np.std(both[:, 2])), float(np.sqrt(np.mean(np.sum(both[:, :2] ** 2, axis=1))))
        if vertical < LEVEL_FLIGHT_FRACTION * max(horizontal, 1e-12) or int(np.argmax(np.median(half_widths, axis=0))) == 2:
            out.append("altitude changes by either agent")
    return "; ".join(out) if out else "more ranges over a longer, more varied path"


def weak_findings(region, world_sigmas, problem, waypoint_dims: int, heights_known: bool, accuracy_m: float | None) -> list[Finding]:
    """The WEAK_REGION and ACCURACY_NOT_MET findings of one solution (see the module docstring)."""
    half = waypoint_half_widths(region, world_sigmas, waypoint_dims)
    if half is None:
        return []
    half = half[:, :waypoint_dims]  # the planar model's heights are given: x, y only
    widest = half.max(axis=1)
    median, largest = float(np.median(widest)), float(widest.max())
    distance = float(np.median(problem.range_m))
    capped = region is not None and region.capped
    weak, short = median > WEAK_EXTENT_FRACTION * distance, accuracy_m is not None and largest > accuracy_m
    if not (weak or short):
        return []
    fix = remedies(problem.ref_position_m, problem.local_position_m, problem.range_m, half, heights_known)
    findings = []
    if weak:
        why = f"its median waypoint 95 % half-width is {median:.3g} m, {median / distance:.0%} of the median range {distance:.3g} m"
        if capped:
            why += "; the region reaches the exploration's caps, so it may be larger still"
        findings.append(Finding(Code.WEAK_REGION, f"one solution, but not determined well enough to act on ({why}); to determine it, fly {fix}"))
    if short:
        k = int(np.argmax(widest))
        findings.append(Finding(Code.ACCURACY_NOT_MET, f"the 95 % region's largest waypoint half-width is {largest:.3g} m (waypoint {k + 1}), beyond "
                                f"the {accuracy_m:g} m required; to meet it, fly {fix}"))
    return findings
