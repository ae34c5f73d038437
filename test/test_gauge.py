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
Test the gauge of the extended model and the identifiability report.

Invariances are exact: the folds of a moved robot agree to rounding (a few 1e-16 m; 1e-14 m
allows the fold solve's own ~1e-16 scatter with margin).
"""

import math
from pathlib import Path

import numpy as np
from prs3_calibration.core.extended_model import EXTENDED_MODEL, ExtendedParameters
from prs3_calibration.core.gauge import gauge_directions, GAUGE_HELD, gauge_representative
from prs3_calibration.core.gauge import held_indices, move_base, move_platform, rotation_about
from prs3_calibration.core.gauge import slide_rail_point
from prs3_calibration.core.identifiability import checked_identifiable, identifiability
from prs3_calibration.core.identifiability import IdentifiabilityError
from prs3_calibration.core.model import KinematicParameters
from prs3_calibration.core.plan import Plan
from prs3_calibration.core.singularity import solve_folds
from prs3_calibration.simulation.as_built import as_built
import pytest

ROOT = Path(__file__).resolve().parents[1]
SIMULATED = KinematicParameters.from_yaml(ROOT / 'config' / 'simulated_robot.yaml')
ROBOT = as_built(SIMULATED, np.random.default_rng(5), 3e-4, math.radians(0.2))
RELEASED = np.repeat(np.arange(3), 4)
Q_LOCKED = np.random.default_rng(6).uniform(0.23, 0.30, size=(12, 2))


def lattice_plan(levels):
    """Return every joint released at each pair of `levels` (m): 3 len(levels)^2 releases."""
    pairs = np.array([(a, b) for a in levels for b in levels])
    return Plan(np.repeat(np.arange(3), len(pairs)), np.tile(pairs, (3, 1)))


def folds_of(robot):
    return solve_folds(robot, RELEASED, Q_LOCKED).q_star


def invariances():
    rotation = rotation_about([0.3, -0.5, 0.8], math.radians(1.0))
    shift = np.array([1e-3, -2e-3, 3e-3])
    moves = {}
    for n, axis in enumerate(np.eye(3)):
        moves[f'base rotation {n}'] = move_base(ROBOT, rotation_about(axis, 0.02), np.zeros(3))
        moves[f'base translation {n}'] = move_base(ROBOT, np.eye(3), 2e-3 * axis)
        moves[f'platform rotation {n}'] = move_platform(ROBOT, rotation_about(axis, 0.02),
                                                        np.zeros(3))
        moves[f'platform translation {n}'] = move_platform(ROBOT, np.eye(3), 2e-3 * axis)
        moves[f'rail slide {n}'] = slide_rail_point(ROBOT, n, 2e-3)
    moves['combined'] = move_platform(move_base(ROBOT, rotation, shift), rotation.T, -shift)
    return moves


@pytest.mark.parametrize('name', sorted(invariances()))
def test_singular_readings_are_invariant(name):
    moved = invariances()[name]
    assert not moved.isclose(ROBOT, atol=1e-6)     # the parameters did change
    assert np.max(np.abs(folds_of(moved) - folds_of(ROBOT))) <= 1e-14


def test_the_15_gauge_directions_are_independent_and_the_held_parameters_span_them():
    directions = gauge_directions(ROBOT)
    assert directions.shape == (15, 36)
    assert np.linalg.matrix_rank(directions) == 15
    # Transversality: the gauge moves the 15 held parameters independently, so holding them
    # removes every invariance.
    held = directions[:, held_indices()]
    singular = np.linalg.svd(held, compute_uv=False)
    assert singular[-1] > 1e-2 * singular[0]


def test_gauge_equivalent_robots_get_the_same_representative():
    reference = gauge_representative(ROBOT)
    for name, moved in invariances().items():
        assert gauge_representative(moved).isclose(reference, atol=1e-12), name
    assert np.max(np.abs(folds_of(reference) - folds_of(ROBOT))) <= 1e-14


def test_the_representative_holds_the_convention():
    nominal = ExtendedParameters.nominal()
    representative = gauge_representative(ROBOT)
    for name in GAUGE_HELD:
        index = EXTENDED_MODEL.parameter_index(name)
        expected = nominal.as_vector()[index]
        assert representative.as_vector()[index] == pytest.approx(expected, abs=1e-15), name
    # A 12-parameter robot in its own frame already holds the convention.
    special = ExtendedParameters.from_12(SIMULATED)
    assert gauge_representative(special, reference=special).isclose(special, atol=1e-15)


def test_a_rich_plan_identifies_21_combinations():
    levels = np.linspace(0.235, 0.295, 4)
    report = identifiability(lattice_plan(levels), ROBOT)
    assert report.required == 21 and report.identifiable == 21 and report.ok
    assert report.distinct_configurations == 48
    assert len(report.free) == 21 and not set(report.free) & set(GAUGE_HELD)
    assert math.isfinite(report.condition_number)
    assert checked_identifiable(report) is report


def test_a_plan_with_too_few_distinct_configurations_is_refused():
    # 48 releases but only 12 distinct configurations (each repeated four times): rank <= 12.
    plan = lattice_plan(np.linspace(0.24, 0.29, 2))
    repeated = plan.take(np.repeat(np.arange(len(plan.released)), 4))
    report = identifiability(repeated, ROBOT)
    assert report.releases == 48 and report.distinct_configurations == 12
    assert report.identifiable <= 12 and not report.ok
    with pytest.raises(IdentifiabilityError, match='12 of the 21|12 distinct configurations'):
        checked_identifiable(report)


def test_the_12_parameter_model_has_no_gauge():
    report = identifiability(lattice_plan(np.linspace(0.235, 0.295, 3)), SIMULATED)
    assert report.model == '12' and report.required == 12 and report.identifiable == 12
