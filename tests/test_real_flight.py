"""The paper's real DSTG flight (Table "UAV localization trial")."""

from pathlib import Path

import numpy as np
import pytest

from fglocal import read_measurements_csv, solve_agent
from fglocal.core.so3 import yaw_pitch_roll_deg

FLIGHT = Path(__file__).resolve().parents[1] / "scenarios" / "dstg_flight.csv"


@pytest.fixture(scope="module")
def result():
    return solve_agent(read_measurements_csv(FLIGHT).agents["uav2"])


def test_best_fit_residual_is_about_4_6_m(result):
    # The best of 300 random-start LMs has RMS 4.653 m; the mirror solution fits at 4.736 m.
    assert result.residual_rms_m == pytest.approx(4.65, abs=0.01)
    assert result.sigma_estimated and result.sigma_m == pytest.approx(np.sqrt(11 * 4.6526**2 / 5), rel=1e-3)


def test_pose_and_uncertainty(result):
    yaw, pitch, roll = yaw_pitch_roll_deg(result.world_R_local)
    assert yaw == pytest.approx(-26.7, abs=0.1)
    np.testing.assert_allclose(result.world_t_local, [-874.6, 612.6, -70.3], atol=0.5)
    # Nearly coplanar flight: the height is poorly determined (about 1.7 km 1-sigma), x and y far better.
    sx, sy, sz = result.world_sigmas.translation_sigma_m
    assert 1500 < sz < 1900 and sx < 0.4 * sz and sy < 0.1 * sz
    assert result.fisher.rank == 6
