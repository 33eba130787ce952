"""The batch range factor's inner arithmetic compiled by numba (issue 14).

gtsam calls a ``CustomFactor`` back into Python at every linearisation and error evaluation; for
one agent's N ranges the numpy form costs some 45 us per call in small-array overhead, which made
the Python callback most of gtsam LM's time. Here one pose's ranges are one compiled loop over the
measurement model's row (:mod:`fglocal.core.measurement_kernel`, lever R l_k) in the chart

    p_k = R l_k + T - x_k,   dist_k = |p_k|,   u_k = p_k / dist_k,
    terms_k = [ (l_k x R^T u_k)^T, (R^T u_k)^T, u_k^T ]   (9 numbers per range),

from which every pose model's Jacobian is a choice of columns (``Model.factor_columns``: for
6 DOF [l x R^T u, R^T u] in gtsam's Pose3 tangent, for the yaw models the z column of the
cross product and world u). ``tests/test_models.py`` checks the choice against ``Model.jacobian``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from fglocal.core import measurement
from fglocal.core.calibration import RangeCalibration
from fglocal.core.compiled import kernel
from fglocal.core.measurement_kernel import range_row


@njit(cache=True)
def _factor_chart(rotation, columns, a, b_t):
    """The model's chart as columns of [l x R^T u, R^T u, u]: with lever q = R l, term j < 3 is
    (q x u) . R e_j, term 3 + j is u . R e_j and term 6 + j is u_j, so each chosen term is a column
    of A (the first kind) or of B_t (the others)."""
    a[:, :] = 0.0
    b_t[:, :] = 0.0
    for j in range(columns.shape[0]):
        c = columns[j]
        for i in range(3):
            if c < 3:
                a[i, j] = rotation[i, c]
            elif c < 6:
                b_t[i, j] = rotation[i, c - 3]
            else:
                b_t[i, j] = 1.0 if i == c - 6 else 0.0


def range_terms_numpy(rotation, translation, ref, local, columns, scale, want_jacobian):
    """:func:`range_terms` in numpy (the measurement model's numpy form): the reference, and the
    form run until the kernel pays."""
    diff, dist = measurement.range_geometry(rotation, translation, ref, local)
    if not want_jacobian:
        return dist, np.zeros((0, len(columns)))
    unit = measurement.unit_vectors(diff, dist)
    terms = np.hstack([measurement.pose3_rows(rotation, local, unit), unit])  # [l x R^T u, R^T u, u]
    return dist, measurement.jacobian(terms[:, columns], dist, scale, RangeCalibration())


# pays: 50 us saved per call; cache load 4-9 ms, compile about 0.6 s of CPU
@kernel(cached_calls=150, compile_calls=12000, reference=range_terms_numpy)
@njit(cache=True)
def range_terms(rotation, translation, ref, local, columns, scale, want_jacobian):
    """(dist (N,), jacobian (N, len(columns)) or (0, len(columns))) of one pose: the chosen
    columns of terms_k (see the module docstring), times 1 + k (``scale`` = k, the range scale
    error), by the measurement model's row (:func:`fglocal.core.measurement_kernel.range_row`)."""
    n = ref.shape[0]
    width = columns.shape[0]
    dist = np.empty(n)
    jacobian = np.zeros((n if want_jacobian else 0, width))
    a, b_t = np.empty((3, width)), np.empty((3, width))
    _factor_chart(rotation, columns, a, b_t)
    for k in range(n):
        lx, ly, lz = local[k, 0], local[k, 1], local[k, 2]
        qx = rotation[0, 0] * lx + rotation[0, 1] * ly + rotation[0, 2] * lz  # q = R l
        qy = rotation[1, 0] * lx + rotation[1, 1] * ly + rotation[1, 2] * lz
        qz = rotation[2, 0] * lx + rotation[2, 1] * ly + rotation[2, 2] * lz
        dx, dy, dz = qx + translation[0] - ref[k, 0], qy + translation[1] - ref[k, 1], qz + translation[2] - ref[k, 2]
        dist[k] = np.sqrt(dx * dx + dy * dy + dz * dz)
        if want_jacobian:
            range_row(qx, qy, qz, dx, dy, dz, dist[k], a, b_t, scale, -1, -1, jacobian, k)
    return dist, jacobian
