"""Every numba kernel of the pipeline compiled ahead of use (``fglocal compile``; issue 22).

By default a kernel runs compiled only once it has paid for itself (:mod:`fglocal.core.compiled`),
so a long job (a sweep, a network, a benchmark) starts on the numpy references and compiles each
kernel mid-run. :func:`compile_kernels` solves a few small seeded problems with every kernel
forced on, which fills numba's on-disk cache with the specialisations the pipeline uses; later
processes then load each kernel (tens of milliseconds) after a few calls instead of compiling it.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from fglocal.core import compiled
from fglocal.core.problem import RangeProblem
from fglocal.factors import range_kernel
from fglocal.initialization import sdp_kernel
from fglocal.models import GravityAligned
from fglocal.pipeline import region_kernel, screen_kernel
from fglocal.pipeline.params import SolveParams
from fglocal.pipeline.solve import solve_rigid

#: every kernel by name
KERNELS = {
    "screen": screen_kernel.screen_kernel,
    "sdp": sdp_kernel.plain_loop,
    "region walks": region_kernel.profile_walks,
    "region evaluate": region_kernel.walk_evaluate,
    "waypoint ellipsoids": region_kernel.fit_waypoint_ellipsoids,
    "region poses": region_kernel.chart_pose_samples,
    "range factor": range_kernel.range_terms,
}


@dataclasses.dataclass(frozen=True)
class CompileReport:
    """What :func:`compile_kernels` did: seconds [s] of wall time in all, and per kernel the number
    of specialisations now in this process (each loaded from numba's cache or compiled)."""

    seconds: float
    specialisations: dict[str, int]


def _problem(rng: np.random.Generator, n: int = 12) -> RangeProblem:
    """A seeded, well-determined 3-D problem (ranges of 1 m noise)."""
    ref = rng.uniform(-800.0, 800.0, (n, 3))
    local = rng.uniform(-300.0, 300.0, (n, 3))
    ranges = np.linalg.norm(local + np.array([900.0, 100.0, 50.0]) - ref, axis=1) + rng.normal(size=n)
    return RangeProblem(ref, local, ranges, sigma_m=np.ones(n))


def compile_kernels() -> CompileReport:
    """Compile (or load) every kernel by solving small problems with each model and calibration."""
    start = time.perf_counter()
    previous = compiled.set_mode("always")
    try:
        rng = np.random.default_rng(22)
        solve_rigid(_problem(rng))
        solve_rigid(_problem(rng), SolveParams(model=GravityAligned(), estimate_bias=True, estimate_scale=True))
    finally:
        compiled.set_mode(previous)
    return CompileReport(time.perf_counter() - start, {name: len(k.dispatcher.overloads) for name, k in KERNELS.items()})
