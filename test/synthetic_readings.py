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

"""Singular readings of the simulated robot computed from the model, for calibrator tests."""

import functools
from pathlib import Path

import numpy as np
from prs3_calibration.core.model import KinematicParameters
from prs3_calibration.core.plan import Plan
from prs3_calibration.core.readings import full_readings
from prs3_calibration.core.singularity import solve_folds
from prs3_calibration.service.dataset import checked_reading

CONFIG = Path(__file__).resolve().parents[1] / 'config'
NOMINAL_FILE = CONFIG / 'nominal_robot.yaml'
TRUE_FILE = CONFIG / 'simulated_robot.yaml'
PLAN_FILE = CONFIG / 'demo_plan.yaml'


def true_robot():
    """Return the simulated robot's true parameters."""
    return KinematicParameters.from_yaml(TRUE_FILE)


def exact_triples(plan=None, params=None):
    """Return (released (N,), q (N, 3) m): exact singular readings of `params` for `plan`."""
    plan = plan or Plan.from_yaml(PLAN_FILE)
    params = params or true_robot()
    folds = solve_folds(params, plan.released, plan.q_locked)
    return plan.released, full_readings(plan.released, plan.q_locked, folds.q_star)


@functools.lru_cache(maxsize=1)
def _default_triples():
    released, q = exact_triples()
    q.setflags(write=False)
    return released, q


def stored_readings(noise_std=0.0, seed=0, repeat=1):
    """
    Return StoredReadings of the default plan on the true robot, with Gaussian noise (m).

    `repeat` > 1 repeats the plan (fresh noise, distinct stamps) for a longer calibration.
    """
    released, exact = _default_triples()
    rng = np.random.default_rng(seed)
    out = []
    for copy in range(repeat):
        noisy = exact + rng.normal(0.0, noise_std, exact.shape) if noise_std else exact
        for n, (joint, q) in enumerate(zip(released, noisy)):
            out.append(checked_reading(int(joint), q, (1000 + copy, 1000 * n), 1e-8, 25))
    return out


def reference_yaml(path, std=1e-7):
    """Write a reference file with the true d01 as a homing prior of `std` (m); return it."""
    d01 = float(true_robot().d0[0])
    Path(path).write_text(f'priors:\n  d01: {{value: {d01!r}, std: {std!r}}}\n')
    return Path(path)
