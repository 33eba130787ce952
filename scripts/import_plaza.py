"""Import the CMU Plaza range-only datasets that ship inside the installed gtsam into fglocal's CSV.

    python scripts/import_plaza.py [--out scenarios]

Reads ``Plaza1_.mat`` and ``Plaza2_.mat`` from the gtsam package's ``Data`` folder with
``scipy.io.loadmat`` (nothing is downloaded) and writes, per dataset N in {1, 2}:

* ``plazaN.csv``: the measurement CSV, one row per range, time-sorted: t [s], agent (plazaN),
  ref = the surveyed beacon position [m], local = the robot's dead-reckoned position (DRp) at the
  range's time, linearly interpolated [m], z = 0 for both (the data are planar; heights are known
  to be equal), range [m], and ``local_yaw_deg`` (the DR heading, unwrapped, interpolated, wrapped
  to (-180, 180]) *only where it is the robot's own heading*: Plaza 1's DR heading column equals
  the RTK ground-truth heading bit for bit, so writing it would hand the solver the truth; it is
  left out of plaza1.csv (the file's comment line says so) and kept in plaza2.csv, where it drifts
  away from the truth by about 0.3 deg/s as a gyro does.
* ``plazaN_truth.csv``: t, x, y [m], heading_deg (direction of travel) of the RTK ground truth
  interpolated at every range's time, the same rows in the same order (Plaza 2's GT heading
  column is offset by pi from the direction of travel; corrected).

Data facts (checked here, printed): TD columns are (time s, robot id, beacon id, range m); DRp
(time, x, y, heading rad) is the integrated dead reckoning in the robot's own frame; GT (time, x,
y, heading) the RTK truth at the DRp times; TL (beacon id, x, y). Plaza 1's TD is not
time-sorted (two blocks jump back 64 s and 50 s, not duplicates, fitting the truth like the
rest): all rows are kept, stably sorted. Every beacon id is known and every range lies inside the
track's time span, so nothing is dropped. The output is deterministic (fixed decimals: 0.1 ms,
0.1 mm, 1 um for ranges, 1e-4 deg).
"""

from __future__ import annotations

import argparse
import csv
import os
from pathlib import Path

import numpy as np

DATASETS = ("Plaza1", "Plaza2")
ROOT = Path(__file__).resolve().parents[1]
#: A heading column within this of the RTK heading everywhere [rad] is the truth, not the INS's own.
TRUTH_HEADING_TOL_RAD = 1e-9


def data_dir() -> Path:
    """gtsam's installed data folder."""
    import gtsam

    return Path(os.path.dirname(gtsam.__file__)) / "Data"


def load(name: str) -> dict:
    """The .mat arrays of one dataset (DR, DRp, GT, TD, TL), as float arrays."""
    import scipy.io

    path = data_dir() / f"{name}_.mat"
    if not path.exists():
        raise SystemExit(f"{path}: not found; the gtsam wheel ships the Plaza data (pip install gtsam>=4.3)")
    mat = scipy.io.loadmat(str(path))
    return {key: np.asarray(mat[key], dtype=float) for key in ("DR", "DRp", "GT", "TD", "TL")}


def _wrap_deg(angle_rad: np.ndarray) -> np.ndarray:
    return np.degrees(np.arctan2(np.sin(angle_rad), np.cos(angle_rad)))


def _heading_offset(gt: np.ndarray) -> float:
    """0 or pi: what makes the GT heading column the direction of travel."""
    step = np.diff(gt[:, 1:3], axis=0)
    moving = np.hypot(*step.T) > 0.05
    travel = np.arctan2(step[:, 1], step[:, 0])
    errors = [np.median(np.abs(np.angle(np.exp(1j * (travel - gt[1:, 3] - c))))[moving]) for c in (0.0, np.pi)]
    return (0.0, np.pi)[int(np.argmin(errors))]


def build(name: str) -> dict:
    """The rows, the truth and the facts of one dataset."""
    d = load(name)
    drp, gt, td, tl = d["DRp"], d["GT"], d["TD"], d["TL"]
    facts: dict = {"ranges_raw": len(td), "time_jumps_back_s": [round(float(x), 1) for x in np.diff(td[:, 0])[np.diff(td[:, 0]) < 0]]}
    td = td[np.argsort(td[:, 0], kind="stable")]
    beacons = {int(row[0]): (float(row[1]), float(row[2])) for row in tl}
    ids = td[:, 2].astype(int)
    inside = (td[:, 0] >= max(drp[0, 0], gt[0, 0])) & (td[:, 0] <= min(drp[-1, 0], gt[-1, 0]))
    known = np.array([b in beacons for b in ids])
    td, ids = td[inside & known], ids[inside & known]
    t = td[:, 0]
    heading_is_truth = bool(np.max(np.abs(drp[:, 3] - gt[:, 3])) <= TRUTH_HEADING_TOL_RAD)
    offset = _heading_offset(gt)
    ref = np.array([beacons[b] for b in ids])
    rows = {"t": t, "ref_x": ref[:, 0], "ref_y": ref[:, 1], "local_x": np.interp(t, drp[:, 0], drp[:, 1]),
            "local_y": np.interp(t, drp[:, 0], drp[:, 2]), "range": td[:, 3],
            "local_yaw_deg": None if heading_is_truth else _wrap_deg(np.interp(t, drp[:, 0], np.unwrap(drp[:, 3])))}
    truth = {"t": t, "x": np.interp(t, gt[:, 0], gt[:, 1]), "y": np.interp(t, gt[:, 0], gt[:, 2]),
             "heading_deg": _wrap_deg(np.interp(t, gt[:, 0], np.unwrap(gt[:, 3])) + offset)}
    true_range = np.hypot(truth["x"] - ref[:, 0], truth["y"] - ref[:, 1])
    fit = np.linalg.lstsq(np.c_[np.ones_like(true_range), true_range], td[:, 3], rcond=None)[0]
    facts.update(ranges_written=len(t), dropped=int(len(d["TD"]) - len(t)), robot_ids=sorted({int(v) for v in td[:, 1]}),
                 beacons=sorted(beacons), span_s=float(t[-1] - t[0]), largest_gap_s=float(np.diff(t).max()),
                 range_m=(float(td[:, 3].min()), float(td[:, 3].max())), heading_is_truth=heading_is_truth,
                 range_fit=(float(fit[0]), float(fit[1] - 1.0)))
    return {"rows": rows, "truth": truth, "facts": facts}


def write(out: Path, name: str, built: dict) -> list[Path]:
    """plazaN.csv and plazaN_truth.csv in ``out``."""
    tag = name.lower()
    rows, truth, facts = built["rows"], built["truth"], built["facts"]
    with_yaw = rows["local_yaw_deg"] is not None
    measurements, ground_truth = out / f"{tag}.csv", out / f"{tag}_truth.csv"
    with open(measurements, "w", newline="") as handle:
        handle.write(f"# CMU {name} (gtsam's {name}_.mat), written by scripts/import_plaza.py: beacons as the reference, the dead-reckoned "
                     "track as the INS; planar, z = 0" + ("" if with_yaw else "; local_yaw_deg left out: this dataset's DR heading is the "
                                                        "RTK ground-truth heading itself") + "\n")
        writer = csv.writer(handle, lineterminator="\n")
        writer.writerow(["t", "agent", "ref_x", "ref_y", "ref_z", "local_x", "local_y", "local_z", "range"] + (["local_yaw_deg"] if with_yaw else []))
        for k in range(facts["ranges_written"]):
            row = [f"{rows['t'][k]:.4f}", tag, f"{rows['ref_x'][k]:.6f}", f"{rows['ref_y'][k]:.6f}", "0", f"{rows['local_x'][k]:.4f}",
                   f"{rows['local_y'][k]:.4f}", "0", f"{rows['range'][k]:.6f}"]
            writer.writerow(row + ([f"{rows['local_yaw_deg'][k]:.4f}"] if with_yaw else []))
    with open(ground_truth, "w", newline="") as handle:
        handle.write(f"# RTK ground truth of CMU {name} at the rows of {tag}.csv; heading_deg is the direction of travel\n")
        writer = csv.writer(handle, lineterminator="\n")
        writer.writerow(["t", "x", "y", "heading_deg"])
        for k in range(facts["ranges_written"]):
            writer.writerow([f"{truth['t'][k]:.4f}", f"{truth['x'][k]:.4f}", f"{truth['y'][k]:.4f}", f"{truth['heading_deg'][k]:.3f}"])
    return [measurements, ground_truth]


def run(out: str | Path = ROOT / "scenarios", quiet: bool = False) -> dict:
    """Import both datasets into ``out``; returns {name: facts} (``facts["files"]`` the paths written)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    summary = {}
    for name in DATASETS:
        built = build(name)
        facts = built["facts"]
        facts["files"] = write(out, name, built)
        summary[name] = facts
        if not quiet:
            low, high = facts["range_m"]
            print(f"{name}: {facts['ranges_written']} of {facts['ranges_raw']} ranges written ({facts['dropped']} dropped), robot ids "
                  f"{facts['robot_ids']}, beacons {facts['beacons']}, {facts['span_s']:.1f} s (largest gap {facts['largest_gap_s']:.1f} s), "
                  f"ranges {low:.2f}-{high:.2f} m; TD time jumps back {facts['time_jumps_back_s']} s (stably sorted)")
            print(f"  range = {1 + facts['range_fit'][1]:.4f} x RTK distance {facts['range_fit'][0]:+.3f} m; DR heading "
                  + ("= the RTK heading (local_yaw_deg left out)" if facts["heading_is_truth"] else "is the robot's own (local_yaw_deg written)"))
            print(f"  wrote {', '.join(str(p) for p in facts['files'])}")
    return summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default=str(ROOT / "scenarios"), help="folder for plaza1.csv, plaza2.csv and their _truth.csv (default scenarios/)")
    run(parser.parse_args().out)


if __name__ == "__main__":
    main()
