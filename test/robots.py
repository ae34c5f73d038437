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

"""Robots and reading generators shared by the calibration and planning tests."""

import math

import numpy as np
from prs3_calibration import KinematicParameters, Reading, solve_folds

DEG = math.pi / 180.0

#: A deliberately asymmetric base robot (different azimuths, legs and rails per branch).
ASYMMETRIC = KinematicParameters(118 * DEG, 241 * DEG, 0.101, (0.298, 0.302, 0.300),
                                 (29.5 * DEG, 30.5 * DEG, 30.2 * DEG), (0.099, 0.101, 0.1))

#: A perturbation of a few mm / tenths of a degree (the docs/design.md order).
PERTURBATION = np.array([0.3 * DEG, -0.2 * DEG, 1.5e-3, 2e-3, -1.5e-3, 1e-3,
                         0.3 * DEG, -0.2 * DEG, 0.25 * DEG, 2e-3, -1e-3, 1.5e-3])


def perturbed(params, scale=1.0):
    """Return `params` moved by `scale` times PERTURBATION."""
    return KinematicParameters.from_vector(params.as_vector() + scale * PERTURBATION)


def readings_of(robot, plan, noise_std=0.0, rng=None):
    """Return the Readings a robot produces for a plan, with Gaussian noise on all encoders."""
    folds = solve_folds(robot, plan.released, plan.q_locked)
    q = folds.readings
    if noise_std:
        q = q + rng.normal(0.0, noise_std, size=q.shape)
    return [Reading(int(joint), triple) for joint, triple in zip(plan.released, q)]
