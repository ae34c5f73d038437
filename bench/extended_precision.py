# Copyright 2026 The prs3_calibration authors
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""
An extended-precision (np.longdouble) solve of the fold equations, written from docs/design.md 2-3.

It shares no code with the package, so tests and benchmarks use it as an independent reference
for singular readings (eps ~1e-19 instead of ~2e-16).
"""

import numpy as np

#: LOCKED[i]: the locked joints when joint i is released (the docs/design.md order).
LOCKED = ((1, 2), (0, 2), (0, 1))


def fold_equations(k, released, q_locked, x):
    """Return (f01, f12, f20, det df/dlam) at x = (lam_0..2, q_released), all np.longdouble."""
    th = np.array([0.0, k[0], k[1]], dtype=np.longdouble)
    r_p, length, gamma, d0 = k[2], k[3:6], k[6:9], k[9:12]
    q = np.empty(3, dtype=np.longdouble)
    q[list(LOCKED[released])] = q_locked
    q[released] = x[3]
    lam, d = x[:3], q + d0
    a = np.stack([d * np.cos(th) * np.cos(gamma) - length * np.cos(lam) * np.cos(th),
                  d * np.sin(th) * np.cos(gamma) - length * np.cos(lam) * np.sin(th),
                  d * np.sin(gamma) + length * np.sin(lam)], axis=-1)
    u = np.stack([length * np.sin(lam) * np.cos(th), length * np.sin(lam) * np.sin(th),
                  length * np.cos(lam)], axis=-1)
    platform = r_p * np.stack([np.cos(th), np.sin(th), np.zeros(3, dtype=np.longdouble)], -1)
    f = np.empty(3, dtype=np.longdouble)
    jac = np.zeros((3, 3), dtype=np.longdouble)
    for row, (i, j) in enumerate(((0, 1), (1, 2), (2, 0))):
        e, e_platform = a[i] - a[j], platform[i] - platform[j]
        f[row] = e @ e - e_platform @ e_platform
        jac[row, i], jac[row, j] = 2 * (e @ u[i]), -2 * (e @ u[j])
    det = (jac[0, 0] * (jac[1, 1] * jac[2, 2] - jac[1, 2] * jac[2, 1])
           - jac[0, 1] * (jac[1, 0] * jac[2, 2] - jac[1, 2] * jac[2, 0])
           + jac[0, 2] * (jac[1, 0] * jac[2, 1] - jac[1, 1] * jac[2, 0]))
    return np.append(f, det)


def extended_precision_fold(params, released, q_locked, lam, q_released, iterations=5):
    """
    Return (x, residual): the fold (lam rad, q_released m) polished in np.longdouble.

    Newton with the equations in extended precision (eps ~1e-19) and a central-difference
    Jacobian solved in double: each step gains ~8 digits, so 5 steps reach the 1e-19 floor.
    """
    k = params.as_vector().astype(np.longdouble)
    locked = np.asarray(q_locked, dtype=np.longdouble)
    x = np.append(np.asarray(lam, dtype=np.longdouble), np.longdouble(q_released))
    h = np.longdouble(1e-7)
    for _ in range(iterations):
        value = fold_equations(k, released, locked, x)
        jac = np.empty((4, 4))
        for c in range(4):
            e = np.zeros(4, dtype=np.longdouble)
            e[c] = h
            jac[:, c] = ((fold_equations(k, released, locked, x + e)
                          - fold_equations(k, released, locked, x - e)) / (2 * h))
        x = x - np.linalg.solve(jac, value.astype(float)).astype(np.longdouble)
    return x, fold_equations(k, released, locked, x)
