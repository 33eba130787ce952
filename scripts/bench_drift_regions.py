"""The INS drift chain's 95 % region against its marginal ellipses: coverage of the true waypoints
on seeded drifting runs, per family, and what the region costs (docs/field.md, "INS drift").

Families (tests/drift_sampling.py ``drifting_run``): a planar ground robot, a 3-D flyer (4 DOF), short
runs (one seed window, the whole chain kept nonlinear), low SNR (3 m range noise), short runs at
5 m, and a drift spec near the simulated INS (the defaults are looser than it, so their ellipses
over-cover). Per family
and run the chain is solved twice in the same process, with the region (``SolveParams()``'s default)
and without (``region=None``); every true waypoint is tested against its ``region_95`` union and
against the marginal's 95 % ellipse (chi2_q(0.95), q = 2 planar, 3 otherwise). The interval is a
bootstrap over runs (the waypoints of one run miss or hit together, so the run is the unit
resampled, 2000 draws, seed fixed); the Wilson interval is that of one waypoint per run (its middle
range), independent trials.

    python scripts/bench_drift_regions.py            # 20 runs per family (several minutes)
    python scripts/bench_drift_regions.py --quick    # 2 short runs per family
    python scripts/bench_drift_regions.py --plaza    # also Plaza 1 with and without the region
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np
from scipy import special

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from fglocal import SolveParams, solve_agent  # noqa: E402
from fglocal.drift import DriftSpec  # noqa: E402
from tests.drift_sampling import drifting_run  # noqa: E402

LEVEL = 0.95
#: family -> (model, drifting_run keywords, --ins-drift SPEC); quick mode shortens the runs.
FAMILIES = {
    "planar ground robot": ("planar", {"dims": 2, "duration_s": 300.0, "sigma_m": 0.3}, ""),
    "3-D flyer": ("4dof", {"dims": 3, "duration_s": 200.0, "sigma_m": 0.3}, ""),
    "short runs": ("4dof", {"dims": 3, "duration_s": 40.0, "sigma_m": 1.0}, ""),
    "low SNR": ("planar", {"dims": 2, "duration_s": 120.0, "sigma_m": 3.0}, ""),
    "short, low SNR": ("4dof", {"dims": 3, "duration_s": 40.0, "sigma_m": 5.0}, ""),
    # the spec near the simulated INS (0.02 m/sqrt(s) walk, 0.15 deg/s heading drift): the defaults are looser
    "matched drift spec": ("planar", {"dims": 2, "duration_s": 150.0, "sigma_m": 0.3}, "time=0.02,distance=0.001,heading=0.003"),
}
QUICK_DURATION_S = {"planar ground robot": 80.0, "3-D flyer": 80.0, "short runs": 30.0, "low SNR": 60.0, "short, low SNR": 30.0,
                    "matched drift spec": 60.0}


class RunOutcome(NamedTuple):
    region_inside: np.ndarray  # (N,) bool
    marginal_inside: np.ndarray  # (N,) bool
    factor_max: float
    seconds_with: float
    seconds_without: float


def marginal_inside(result, world: np.ndarray, level: float = LEVEL) -> np.ndarray:
    """(N,) is each true waypoint inside its marginal 95 % ellipse (chi2_q, q the model's waypoint dimensions)?"""
    q = result.region.waypoint_dims if result.region is not None else (2 if result.model == "planar" else 3)
    error = (world - result.waypoints_world_m)[:, :q]
    cov = result.world_sigmas.waypoint_covariance_m2[:, :q, :q]
    return np.einsum("ni,nij,nj->n", error, np.linalg.inv(cov), error) <= special.chdtri(q, 1.0 - level)


def one_run(model: str, keywords: dict, spec: str, seed: int) -> RunOutcome:
    problem, world, _ = drifting_run(np.random.default_rng(seed), **keywords)
    started = time.perf_counter()
    with_region = solve_agent(problem, SolveParams(model=model, ins_drift=DriftSpec.parse(spec)))
    middle = time.perf_counter()
    solve_agent(problem, SolveParams(model=model, ins_drift=DriftSpec.parse(spec), region=None))
    ended = time.perf_counter()
    region = with_region.region
    return RunOutcome(region.contains_waypoints(world), marginal_inside(with_region, world), float(region.factors.max()),
                      middle - started, ended - middle)


def bootstrap_share(hits: list, draws: int = 2000, seed: int = 7) -> tuple[float, float, float]:
    """(pooled share, 2.5 %, 97.5 % bootstrap quantiles), resampling whole runs."""
    counts = np.array([np.sum(h) for h in hits], dtype=float)
    sizes = np.array([len(h) for h in hits], dtype=float)
    pick = np.random.default_rng(seed).integers(0, len(hits), size=(draws, len(hits)))
    shares = counts[pick].sum(axis=1) / sizes[pick].sum(axis=1)
    return float(counts.sum() / sizes.sum()), float(np.quantile(shares, 0.025)), float(np.quantile(shares, 0.975))


def wilson(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """The Wilson score 95 % interval of k successes in n trials."""
    if n == 0:
        return 0.0, 1.0
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return centre - half, centre + half


def family_row(name: str, outcomes: list) -> dict:
    region = bootstrap_share([o.region_inside for o in outcomes])
    marginal = bootstrap_share([o.marginal_inside for o in outcomes])
    middle_region = sum(bool(o.region_inside[len(o.region_inside) // 2]) for o in outcomes)
    middle_marginal = sum(bool(o.marginal_inside[len(o.marginal_inside) // 2]) for o in outcomes)
    n = len(outcomes)
    with_s, without_s = sum(o.seconds_with for o in outcomes), sum(o.seconds_without for o in outcomes)
    return {"family": name, "runs": n, "waypoints": int(sum(len(o.region_inside) for o in outcomes)),
            "region": region, "marginal": marginal, "middle_region": (middle_region, n, wilson(middle_region, n)),
            "middle_marginal": (middle_marginal, n, wilson(middle_marginal, n)),
            "factor_max": max(o.factor_max for o in outcomes), "seconds_with": with_s, "seconds_without": without_s}


def plaza_timing() -> dict:
    """Plaza 1 (docs/field.md's command) with and without the region, in this process."""
    from fglocal import read_measurements_csv

    star = read_measurements_csv(ROOT / "scenarios" / "plaza1.csv")
    (problem,) = star.agents.values()
    params = SolveParams(model="planar", estimate_bias=True, estimate_scale=True, ins_drift=DriftSpec())
    out = {}
    for label, p in (("without", dataclasses.replace(params, region=None)), ("with", params)):
        started = time.perf_counter()
        result = solve_agent(problem, p)
        out[label] = time.perf_counter() - started
        if result.region is not None:
            out["region_s"], out["waypoints"] = result.timings_s["region"], result.drift.waypoints
    return out


def run(quick: bool = False, runs: int | None = None, seed: int = 0, plaza: bool = False) -> dict:
    runs = runs if runs is not None else (2 if quick else 20)
    print(f"INS drift chain: 95 % region_95 vs the marginal's 95 % ellipses, {runs} seeded runs per family"
          f"{' (quick: short runs)' if quick else ''}")
    print(f"{'family':<20} {'runs':>4} {'wpts':>6}  {'region [95 % CI]':>22}  {'marginal [95 % CI]':>22}  {'middle wpt region / marginal':>28}"
          f"  {'g max':>6}  {'s with':>7} {'s w/o':>7} {'ratio':>5}")
    rows = []
    for name, (model, keywords, spec) in FAMILIES.items():
        kw = dict(keywords, duration_s=QUICK_DURATION_S[name]) if quick else keywords
        outcomes = [one_run(model, kw, spec, seed + k) for k in range(runs)]
        row = family_row(name, outcomes)
        rows.append(row)
        (r, rl, rh), (m, ml, mh) = row["region"], row["marginal"]
        (kr, n, _), (km, _, _) = row["middle_region"], row["middle_marginal"]
        print(f"{name:<20} {row['runs']:>4} {row['waypoints']:>6}  {r:6.1%} [{rl:6.1%}, {rh:6.1%}]  {m:6.1%} [{ml:6.1%}, {mh:6.1%}]"
              f"  {f'{kr}/{n} / {km}/{n}':>28}  {row['factor_max']:6.3f}  {row['seconds_with']:7.1f} {row['seconds_without']:7.1f}"
              f" {row['seconds_with'] / row['seconds_without']:5.2f}")
    worst = min(rows, key=lambda row: row["region"][0])
    print(f"worst cell: {worst['family']}, region {worst['region'][0]:.1%} (marginal {worst['marginal'][0]:.1%})")
    figures = {"config": {"quick": quick, "runs": runs, "seed": seed, "level": LEVEL}, "rows": rows, "worst": worst["family"]}
    if plaza:
        timing = plaza_timing()
        print(f"Plaza 1 (planar, bias, scale, --ins-drift; {timing['waypoints']} waypoints): {timing['without']:.1f} s without the region, "
              f"{timing['with']:.1f} s with ({timing['region_s']:.1f} s region), ratio {timing['with'] / timing['without']:.2f}")
        figures["plaza"] = timing
    return figures


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="2 short runs per family")
    parser.add_argument("--runs", type=int, default=None, help="seeded runs per family (default 20; quick 2)")
    parser.add_argument("--seed", type=int, default=0, help="first seed")
    parser.add_argument("--plaza", action="store_true", help="also time Plaza 1 with and without the region")
    args = parser.parse_args(argv)
    if args.runs is not None and args.runs < 1:
        parser.error(f"--runs must be a whole number >= 1, got {args.runs}")
    started = time.perf_counter()
    run(quick=args.quick, runs=args.runs, seed=args.seed, plaza=args.plaza)
    print(f"total {time.perf_counter() - started:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
