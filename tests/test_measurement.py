"""The measurement model (fglocal/core/measurement.py) and its compiled twin (measurement_kernel.py).

The one residual and Jacobian row every solver evaluates: the compiled row against the numpy
reference, both against central differences of the residual itself in an arbitrary chart (a
random lever, rotation tangent and translation columns, with and without the range bias and
scale), the degenerate zero range, and the broadcast shapes the batched callers use.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fglocal.core import measurement
from fglocal.core.calibration import RangeCalibration
from fglocal.core.measurement_kernel import range_residual, range_row
from fglocal.core.so3 import exp_map
from tests.tolerances import JACOBIAN_REL, KERNEL_REL

CALIBRATIONS = [RangeCalibration(), RangeCalibration(bias=True), RangeCalibration(scale=True), RangeCalibration(bias=True, scale=True)]


def _chart(rng, dof):
    """A random chart: pivot, lever q, rotation tangent A (3, dof), translation columns B_t (3, dof)."""
    return rng.normal(scale=300.0, size=3), rng.normal(scale=500.0, size=3), rng.normal(size=(3, dof)), rng.normal(size=(3, dof))


def _residual_at(delta, pivot, lever, a, b_t, x, measured, bias, scale, calibration, dof):
    """r after the step: p' = Exp(A delta) q + pivot + B_t delta, the calibration shifted by its coordinates."""
    p = exp_map(a @ delta[:dof]) @ lever + pivot + b_t @ delta[:dof]
    column = dof
    if calibration.bias:
        bias, column = bias + delta[column], column + 1
    if calibration.scale:
        scale = scale + delta[column]
    return float(measurement.residuals(np.linalg.norm(p - x), bias, scale, measured))


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), dof=st.sampled_from([3, 4, 6]), which=st.integers(0, 3))
def test_the_row_is_the_derivative_of_the_residual(seed, dof, which):
    rng = np.random.default_rng(seed)
    calibration = CALIBRATIONS[which]
    pivot, lever, a, b_t = _chart(rng, dof)
    x = pivot + lever + rng.normal(scale=400.0, size=3)
    bias, scale, measured = rng.normal(scale=5.0), rng.uniform(-0.05, 0.05), rng.uniform(100.0, 1000.0)
    d = dof + calibration.count
    diff = lever + pivot - x
    dist = np.linalg.norm(diff)
    # numpy reference
    rows = measurement.pose_rows(lever[None], measurement.unit_vectors(diff[None], dist[None]), a, b_t)
    reference = measurement.jacobian(rows, dist[None], scale, calibration)[0]
    # compiled
    row = np.empty((1, d))
    bias_col = dof if calibration.bias else -1
    scale_col = dof + int(calibration.bias) if calibration.scale else -1
    range_row(lever[0], lever[1], lever[2], diff[0], diff[1], diff[2], dist, a, b_t, scale, bias_col, scale_col, row, 0)
    row = row[0]
    np.testing.assert_allclose(row, reference, rtol=KERNEL_REL, atol=KERNEL_REL * np.max(np.abs(reference)))
    assert range_residual(dist, bias, scale, measured) == pytest.approx(float(measurement.residuals(dist, bias, scale, measured)), rel=KERNEL_REL)
    # central differences of the residual itself
    h = 1e-6
    numeric = np.array([(_residual_at(h * e, pivot, lever, a, b_t, x, measured, bias, scale, calibration, dof)
                         - _residual_at(-h * e, pivot, lever, a, b_t, x, measured, bias, scale, calibration, dof)) / (2 * h) for e in np.eye(d)])
    np.testing.assert_allclose(row, numeric, rtol=JACOBIAN_REL, atol=JACOBIAN_REL * np.max(np.abs(numeric)))


def test_a_zero_range_has_a_zero_pose_row_and_keeps_its_calibration_columns(rng):
    _, lever, a, b_t = _chart(rng, 6)
    row = np.full((2, 8), np.nan)
    range_row(lever[0], lever[1], lever[2], 0.0, 0.0, 0.0, 0.0, a, b_t, 0.02, 6, 7, row, 1)
    np.testing.assert_array_equal(row[1], [0, 0, 0, 0, 0, 0, 1, 0])
    assert np.isnan(row[0]).all()  # only its own row is written
    unit = measurement.unit_vectors(np.zeros((1, 3)), np.zeros(1))
    np.testing.assert_array_equal(measurement.jacobian(measurement.pose_rows(lever[None], unit, a, b_t), np.zeros(1), 0.02,
                                                       RangeCalibration(bias=True, scale=True)), [[0, 0, 0, 0, 0, 0, 1, 0]])


def test_batched_calibration_values_broadcast_per_batch_element(rng):
    dist = rng.uniform(10.0, 20.0, size=(3, 5))
    bias, scale = np.array([1.0, 2.0, 3.0]), np.array([0.0, 0.1, -0.1])
    expected = (1.0 + scale[:, None]) * dist + bias[:, None]
    np.testing.assert_allclose(measurement.predicted(dist, bias, scale), expected)
    np.testing.assert_allclose(measurement.predicted(dist, bias[:, None], scale[:, None]), expected)
    rows = rng.normal(size=(3, 5, 4))
    jac = measurement.jacobian(rows, dist, scale, RangeCalibration(scale=True))
    np.testing.assert_allclose(jac[..., :4], rows * (1.0 + scale)[:, None, None])
    np.testing.assert_allclose(jac[..., 4], dist)


def test_the_pose3_row_is_the_model_chart_row(rng):
    """[(l x R^T u), R^T u] is the lever-form row with q = R l, A = R, B_t = R (gtsam's Pose3 tangent)."""
    rotation = exp_map(rng.normal(size=3))
    local, diff = rng.normal(scale=100.0, size=(7, 3)), rng.normal(scale=300.0, size=(7, 3))
    dist = np.linalg.norm(diff, axis=1)
    unit = measurement.unit_vectors(diff, dist)
    np.testing.assert_allclose(measurement.pose3_rows(rotation, local, unit), measurement.pose_rows(local @ rotation.T, unit, np.hstack([rotation, np.zeros((3, 3))]),
                                                                                                  np.hstack([np.zeros((3, 3)), rotation])), rtol=1e-12, atol=1e-9)
