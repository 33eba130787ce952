"""The batch range factor's inner arithmetic compiled by numba (issue 14).

gtsam calls a ``CustomFactor`` back into Python at every linearisation and error evaluation; for
one agent's N ranges the numpy form costs some 45 us per call in small-array overhead, which made
the Python callback most of gtsam LM's time. Here one pose's ranges are one compiled loop:

    p_k = R l_k + T - x_k,   dist_k = |p_k|,   u_k = p_k / dist_k,
    terms_k = [ (l_k x R^T u_k)^T, (R^T u_k)^T, u_k^T ]   (9 numbers per range),

from which every pose model's Jacobian is a choice of columns (``Model.factor_columns``: for
6 DOF [l x R^T u, R^T u] in gtsam's Pose3 tangent, for the yaw models the z column of the
cross product and world u). ``tests/test_models.py`` checks the choice against ``Model.jacobian``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from fglocal.core.compiled import kernel

_MIN_DISTANCE = 1e-12  # as fglocal.models.base.MIN_DISTANCE: below it the direction is 0


def range_terms_numpy(rotation, translation, ref, local, columns, factor, want_jacobian):
    """:func:`range_terms` in numpy: the reference, and the form run until the kernel pays."""
    p = local @ rotation.T + translation - ref
    dist = np.sqrt(np.einsum("ki,ki->k", p, p))
    if not want_jacobian:
        return dist, np.zeros((0, len(columns)))
    u = np.where((dist >= _MIN_DISTANCE)[:, None], p / np.maximum(dist, _MIN_DISTANCE)[:, None], 0.0)
    v = u @ rotation  # R^T u, row by row
    terms = np.hstack([np.cross(local, v), v, u])
    return dist, factor * terms[:, columns]


# pays: 50 us saved per call; cache load 4-9 ms, compile about 0.6 s of CPU
@kernel(cached_calls=150, compile_calls=12000, reference=range_terms_numpy)
@njit(cache=True)
def range_terms(rotation, translation, ref, local, columns, factor, want_jacobian):
    """(dist (N,), jacobian (N, len(columns)) or (0, len(columns))) of one pose: the chosen
    columns of terms_k (see the module docstring), times ``factor`` (1 + k with a range scale)."""
    n = ref.shape[0]
    width = columns.shape[0]
    dist = np.empty(n)
    jacobian = np.zeros((n if want_jacobian else 0, width))
    terms = np.empty(9)
    for k in range(n):
        lx, ly, lz = local[k, 0], local[k, 1], local[k, 2]
        px = rotation[0, 0] * lx + rotation[0, 1] * ly + rotation[0, 2] * lz + translation[0] - ref[k, 0]
        py = rotation[1, 0] * lx + rotation[1, 1] * ly + rotation[1, 2] * lz + translation[1] - ref[k, 1]
        pz = rotation[2, 0] * lx + rotation[2, 1] * ly + rotation[2, 2] * lz + translation[2] - ref[k, 2]
        d = np.sqrt(px * px + py * py + pz * pz)
        dist[k] = d
        if want_jacobian and d >= _MIN_DISTANCE:
            ux, uy, uz = px / d, py / d, pz / d
            vx = rotation[0, 0] * ux + rotation[1, 0] * uy + rotation[2, 0] * uz  # R^T u
            vy = rotation[0, 1] * ux + rotation[1, 1] * uy + rotation[2, 1] * uz
            vz = rotation[0, 2] * ux + rotation[1, 2] * uy + rotation[2, 2] * uz
            terms[0], terms[1], terms[2] = ly * vz - lz * vy, lz * vx - lx * vz, lx * vy - ly * vx
            terms[3], terms[4], terms[5] = vx, vy, vz
            terms[6], terms[7], terms[8] = ux, uy, uz
            for j in range(width):
                jacobian[k, j] = factor * terms[columns[j]]
    return dist, jacobian
