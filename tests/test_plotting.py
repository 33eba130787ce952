"""The figures (fglocal.io.plotting): each entry point makes a Figure with the axes and legend
entries a reader needs (issue 22)."""

from pathlib import Path

import numpy as np
import pytest

from fglocal import RangeProblem, SolveParams, solve_agent
from fglocal.io.csv_files import read_measurements_csv
from fglocal.io.plotting import plot_plans, plot_solve, plot_sweep

FLIGHT = Path(__file__).resolve().parents[1] / "scenarios" / "dstg_flight.csv"
PLANS = [Path(__file__).resolve().parents[1] / "scenarios" / name for name in ("plan_good.csv", "plan_parallel_lines.csv")]


def _labels(axes) -> list[str]:
    legend = axes.get_legend()
    return [] if legend is None else [t.get_text() for t in legend.get_texts()]


@pytest.fixture(scope="module")
def flight():
    star = read_measurements_csv(FLIGHT)
    return dict(star.agents), {name: solve_agent(p) for name, p in star.agents.items()}


def test_the_flight_figure_has_a_3d_view_a_top_view_and_altitude_to_scale(flight):
    problems, results = flight
    figure = plot_solve(problems, results)
    view3d, top, altitude = figure.axes
    assert view3d.name == "3d" and top.get_title().startswith("top view") and altitude.get_ylabel() == "z [m]"
    assert top.get_aspect() == 1.0  # x and y share their unit
    box = np.asarray(view3d.get_box_aspect())
    spans = np.array([np.ptp(view3d.get_xlim()), np.ptp(view3d.get_ylim()), np.ptp(view3d.get_zlim())])
    np.testing.assert_allclose(box / box.max(), spans / spans.max(), rtol=1e-6)  # one metre is one length on every axis
    assert altitude.get_xlabel() == "t [s] from the first range"
    labels = _labels(top)
    assert "reference (GPS)" in labels and "uav2 estimate (ambiguous)" in labels
    assert "uav2 95 % region, part 1: about the estimate" in labels
    assert "uav2 95 % region, part 2: about alternative 1" in labels  # the mirror's part, named as such
    assert any(label.startswith("uav2 alternative 1 (p = ") and label.endswith("mirror solution") for label in labels)


def _two_agents():
    from fglocal.simulation.scenario import simulate

    scenario = simulate(12, snr_db=40.0, seed=3, agents=2)
    problems = dict(scenario.star.agents)
    results = {name: solve_agent(p) for name, p in problems.items()}
    truth = {name: scenario.truth[name].world_position_m for name in problems}
    return problems, results, truth


def test_truth_adds_an_error_panel_and_each_agent_has_its_own_colour():
    problems, results, truth = _two_agents()
    figure = plot_solve(problems, results, truth=truth)
    assert len(figure.axes) == 4
    error = figure.axes[3]
    assert error.get_title() == "error against the truth"
    names = list(problems)
    lines = {line.get_label(): line for line in error.get_lines()}
    assert {f"{n} |estimate - truth|" for n in names} <= set(lines)
    assert lines[f"{names[0]} |estimate - truth|"].get_color() != lines[f"{names[1]} |estimate - truth|"].get_color()
    error_m = lines[f"{names[0]} |estimate - truth|"].get_ydata()
    expected = np.linalg.norm(results[names[0]].waypoints_world_m - truth[names[0]], axis=1)
    np.testing.assert_allclose(error_m, expected)
    assert f"{names[0]} truth" in _labels(figure.axes[1])


def _planar_beacons(sigma_m: float):
    """A ground robot on a lawnmower path ranging to 4 fixed beacons (heights 0)."""
    rng = np.random.default_rng(7)
    beacons = np.array([[-40.0, 10.0, 0.0], [20.0, 60.0, 0.0], [25.0, -5.0, 0.0], [-15.0, -10.0, 0.0]])
    n = 60
    s = np.linspace(0.0, 1.0, n)
    local = np.column_stack([30 * np.sin(6 * np.pi * s), 40 * s, np.zeros(n)])
    yaw = 0.4
    rot = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    world = local @ rot.T + np.array([-10.0, 5.0, 0.0])
    ref = beacons[np.arange(n) % 4]
    ranges = np.linalg.norm(world - ref, axis=1) + sigma_m * rng.standard_normal(n)
    problem = RangeProblem(ref, local, ranges, sigma_m=np.full(n, sigma_m), time_s=np.arange(n) * 0.5, agent="robot")
    return problem, world


def test_the_planar_figure_is_a_2d_view_with_beacons_as_points_and_magnified_regions():
    problem, world = _planar_beacons(0.02)
    result = solve_agent(problem, SolveParams(model="planar"))
    figure = plot_solve({"robot": problem}, {"robot": result}, truth={"robot": world})
    assert all(ax.name != "3d" for ax in figure.axes) and len(figure.axes) == 3
    top = figure.axes[0]
    beacons = [line for line in top.get_lines() if line.get_label() == "beacons (4)"]
    assert len(beacons) == 1 and beacons[0].get_linestyle() == "None" and len(beacons[0].get_xdata()) == 4
    labels = _labels(top)
    region = [label for label in labels if "95 % region" in label]
    assert region and "drawn x" in region[0]  # centimetre regions on a 100 m plot: magnified, the factor said
    assert top.get_aspect() == 1.0


def test_plans_are_a_grid_with_95_percent_ellipsoids_verdicts_and_the_informative_waypoints():
    from fglocal.io.plan_report import plan_files
    from fglocal.planning.plan import PlanParams

    plans = plan_files(PLANS + PLANS[:1], PlanParams(sigma_m=5.0, region_trials=0))
    figure = plot_plans(plans)
    assert len(figure.axes) == 3
    geometry = figure.axes[0].get_subplotspec().get_geometry()
    assert geometry[:2] == (2, 2)  # a grid, not a strip
    good, lines = figure.axes[0], figure.axes[1]
    assert "uav2: ok" in good.get_title(loc="left")
    assert "uav2: unobservable - both agents flew straight lines" in lines.get_title(loc="left")
    labels = _labels(good)
    assert any(label.startswith("uav2 predicted 95 % ellipsoids") for label in labels)
    assert any(label.startswith("uav2 most informative waypoints (") for label in labels)


def test_the_sweep_figure_has_coverage_efficiency_and_nees_per_n():
    cells = [{"method": "fglocal", "kind": "random_walk", "n": n, "snr_db": snr, "region_coverage": 0.95, "gaussian_coverage": 0.8,
              "efficiency_translation": 1.0 + 1 / snr, "efficiency_rotation": 1.0, "nees_mean": 6.0 + n / snr}
             for n in (8, 30) for snr in (10.0, 30.0, 60.0)]
    cells[0]["nees_mean"] = None  # a cell without a NEES is a gap, not an error
    figure = plot_sweep(cells)
    coverage, efficiency, nees = figure.axes
    assert [ax.get_title() for ax in figure.axes] == ["coverage", "efficiency", "NEES"]
    assert all(ax.get_xlabel() == "SNR [dB]" for ax in figure.axes)
    assert {"N = 8: 95 % region", "N = 30: 95 % region", "target 0.95"} <= set(_labels(coverage))
    assert {"N = 8", "N = 30"} <= set(_labels(nees))
    n8 = next(line for line in nees.get_lines() if line.get_label() == "N = 8")
    assert np.isnan(n8.get_ydata()[0]) and list(n8.get_xdata()) == [10.0, 30.0, 60.0]


def test_sweep_writes_its_plot(tmp_path):
    from fglocal.cli.main import main

    plot = tmp_path / "sweep.png"
    assert main(["sweep", "--snr", "20,40", "--n", "8", "--trials", "2", "--method", "fglocal", "--out", str(tmp_path / "s.jsonl"),
                 "--no-progress", "--plot", str(plot)]) == 0
    assert plot.stat().st_size > 10_000


def test_a_figure_that_fails_to_save_leaves_no_file(tmp_path):
    from fglocal.cli.common import save_figure
    from fglocal.errors import InputError

    class Failing:
        def savefig(self, handle, **kwargs):
            handle.write(b"half a png")
            raise OSError(28, "No space left on device")

    target = tmp_path / "plot.png"
    with pytest.raises(InputError, match="cannot write"):
        save_figure(Failing(), str(target), None)
    assert list(tmp_path.iterdir()) == []
