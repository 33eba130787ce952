"""Peak memory and time per row of ``fglocal solve`` on one agent with 1e3 .. 1e6 (or more) ranges.

Run:  python scripts/bench_memory.py [--quick] [--sizes 1000,10000,100000,1000000]

For each size a seeded single-agent measurement CSV is written (smooth random paths, sigma 1 m,
``random_pair`` geometry), then ``fglocal solve FILE --json OUT`` runs in a fresh process that
reports its own peak resident memory (``ru_maxrss``) and wall time. Printed per size: the file's
size, the wall time and the time per row, the peak memory and the memory per row above a 1,000-row
run (the interpreter and libraries), and the status. The search screens at most
``SearchSettings.screen_rows`` ranges and every other stage works in chunks, so memory grows
linearly with a small constant (issue 15: the old search held about 13 kB per row, and a 1.9 M-row
file was killed at 24 GB). Nothing here asserts; ``run()`` returns the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def write_problem(path: Path, n: int, seed: int = 0) -> None:
    """A seeded one-agent measurement CSV with ``n`` ranges (written in blocks)."""
    from fglocal.network.simulation import random_pair

    rng = np.random.default_rng(seed)
    ref, local, rot, t = random_pair(rng, n)
    ranges = np.linalg.norm(local @ rot.T + t - ref, axis=1) + rng.normal(size=n)
    with open(path, "w") as handle:
        handle.write("agent,ref_x,ref_y,ref_z,local_x,local_y,local_z,range,sigma\n")
        for lo in range(0, n, 100_000):
            block = np.column_stack([ref[lo:lo + 100_000], local[lo:lo + 100_000], ranges[lo:lo + 100_000], np.ones(len(ranges[lo:lo + 100_000]))])
            handle.write("".join("a," + ",".join(f"{v:.6f}" for v in row) + "\n" for row in block))


def child(csv_path: str, json_path: str) -> None:
    """Run ``fglocal solve`` here and print {"code", "seconds", "peak_mb"} as the last line."""
    import resource

    from fglocal.cli.main import main

    start = time.perf_counter()
    code = main(["solve", csv_path, "--json", json_path])
    seconds = time.perf_counter() - start
    print(json.dumps({"code": code, "seconds": seconds, "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}))


def run(quick: bool = False, sizes: tuple[int, ...] | None = None) -> dict:
    sizes = sizes or ((1_000, 10_000) if quick else (1_000, 10_000, 100_000, 1_000_000))
    rows = {}
    print("fglocal solve on one agent: peak memory and time per row (a fresh process per size)")
    print(f"{'rows':>9} {'file MB':>8} {'wall s':>8} {'us/row':>8} {'peak MB':>8} {'kB/row':>7} status")
    base_mb = None
    with tempfile.TemporaryDirectory() as folder:
        for n in sizes:
            csv_path, json_path = Path(folder) / f"agent_{n}.csv", Path(folder) / f"agent_{n}.json"
            write_problem(csv_path, n)
            done = subprocess.run([sys.executable, __file__, "--child", str(csv_path), str(json_path)], capture_output=True, text=True,
                                  env={**os.environ, "PYTHONWARNINGS": "ignore"})
            if done.returncode != 0:
                print(f"{n:9d} failed: {done.stderr.strip().splitlines()[-1] if done.stderr.strip() else done.returncode}")
                rows[n] = {"failed": True}
                continue
            figures = json.loads(done.stdout.strip().splitlines()[-1])
            status = json.loads(json_path.read_text())["agents"]["a"]["status"] if json_path.exists() else "-"
            base_mb = figures["peak_mb"] if base_mb is None else base_mb
            per_row = (figures["peak_mb"] - base_mb) * 1024.0 / max(n - sizes[0], 1) if n > sizes[0] else float("nan")
            rows[n] = {"file_mb": csv_path.stat().st_size / 2**20, "seconds": figures["seconds"], "us_per_row": 1e6 * figures["seconds"] / n,
                       "peak_mb": figures["peak_mb"], "kb_per_row_above_smallest": per_row, "status": status}
            r = rows[n]
            print(f"{n:9d} {r['file_mb']:8.1f} {r['seconds']:8.1f} {r['us_per_row']:8.1f} {r['peak_mb']:8.0f} {per_row:7.2f} {status}")
    return {"config": {"quick": quick, "sizes": list(sizes)}, "rows": rows}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="1e3 and 1e4 rows")
    parser.add_argument("--sizes", help="comma-separated row counts, e.g. 1000,10000,100000,1000000,2000000")
    parser.add_argument("--child", nargs=2, metavar=("CSV", "JSON"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child(*args.child)
        return
    sizes = tuple(int(float(s)) for s in args.sizes.split(",")) if args.sizes else None
    run(quick=args.quick, sizes=sizes)


if __name__ == "__main__":
    main()
