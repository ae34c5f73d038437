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

"""Tests of calibrate(): exact recovery, fixed parameters, priors, references, failures."""

import numpy as np
from prs3_calibration import (
    calibrate, CalibrationError, forward_kinematics, grid_plan,
    HeightReference, KinematicParameters, load_references, paper_plan, PARAMETER_NAMES, Plan,
    Reading)
import pytest
from robots import BASES, fine_candidates, perturbed, readings_of

NOMINAL = KinematicParameters.nominal()


@pytest.fixture(scope='module')
def unequal_plans():
    """Return a 75-release grid plan with unequal locks over the feasible band, per base."""
    return {name: grid_plan(fine_candidates(name), 75) for name in BASES}


@pytest.mark.parametrize('base_name', sorted(BASES))
@pytest.mark.parametrize('plan_name', ['paper', 'unequal-75'])
def test_noise_free_readings_recover_every_parameter(base_name, plan_name, unequal_plans):
    base = BASES[base_name]
    true = perturbed(base)
    plan = paper_plan(base) if plan_name == 'paper' else unequal_plans[base_name]
    assert plan_name == 'paper' or np.any(plan.q_locked[:, 0] != plan.q_locked[:, 1])
    # Noise-free readings determine the common height too: nothing is held.
    result = calibrate(readings_of(true, plan), base, height_prior_std=None)
    assert result.success, result.message
    error = np.abs(result.parameters.as_vector() - true.as_vector())
    assert np.max(error) <= 1e-10, dict(zip(PARAMETER_NAMES, error))
    assert result.rms_residual <= 1e-12
    assert result.readings_used == len(plan)


def test_fixed_parameter_is_held_and_the_rest_recovered(unequal_plans):
    true = perturbed(NOMINAL)
    initial = NOMINAL.replace(d01=true.d0[0], gamma2=true.gamma[1])
    result = calibrate(readings_of(true, unequal_plans['nominal']), initial,
                       fixed=('d01', 'gamma2'))
    assert result.parameters.d0[0] == initial.d0[0]
    assert result.parameters.gamma[1] == initial.gamma[1]
    assert result.std_dev[PARAMETER_NAMES.index('d01')] == 0.0
    assert result.free == tuple(n for n in PARAMETER_NAMES if n not in ('d01', 'gamma2'))
    assert result.reference == 'held'
    assert np.max(np.abs(result.parameters.as_vector() - true.as_vector())) <= 1e-10


def test_a_tight_prior_pins_its_parameter(unequal_plans):
    true = perturbed(NOMINAL)
    rng = np.random.default_rng(3)
    readings = readings_of(true, unequal_plans['nominal'], 1e-6, rng)
    pinned = true.d0[1] + 5e-4       # deliberately wrong by 0.5 mm, held within 1e-8 m
    result = calibrate(readings, NOMINAL, priors={'d02': (pinned, 1e-8)}, noise_std=1e-6)
    assert abs(result.parameters.d0[1] - pinned) <= 5e-8
    assert result.std_dev[PARAMETER_NAMES.index('d02')] <= 1e-8
    assert result.reference == 'prior'
    loose = calibrate(readings, NOMINAL, priors={'d02': (pinned, 1.0)}, noise_std=1e-6)
    assert abs(loose.parameters.d0[1] - pinned) > 1e-4   # a loose prior does not pin it


def test_height_reference_fixes_the_absolute_height(unequal_plans):
    true = perturbed(NOMINAL)
    plan = unequal_plans['nominal']
    rng = np.random.default_rng(5)
    readings = readings_of(true, plan, 1e-6, rng)
    q_ref = np.array([0.26, 0.26, 0.26])
    z_true = float(forward_kinematics(true, q_ref).position[2])
    without = calibrate(readings, NOMINAL, noise_std=1e-6, height_prior_std=None)
    with_ref = calibrate(readings, NOMINAL, noise_std=1e-6,
                         references=[HeightReference(q_ref, z_true + 1e-6 * rng.normal(), 1e-6)])
    assert with_ref.reference == 'measured points' and without.reference == 'none'
    assert any('no absolute reference' in w for w in without.warnings)
    assert not any('no absolute reference' in w for w in with_ref.warnings)
    d0 = [PARAMETER_NAMES.index(n) for n in ('d01', 'd02', 'd03')]
    assert np.all(with_ref.std_dev[d0] < without.std_dev[d0] / 10)
    z_hat = float(forward_kinematics(with_ref.parameters, q_ref).position[2])
    assert abs(z_hat - z_true) < 5e-6


def test_progress_is_reported_every_iteration(unequal_plans):
    true = perturbed(NOMINAL)
    calls = []
    result = calibrate(readings_of(true, paper_plan(NOMINAL)), NOMINAL,
                       progress=lambda *args: calls.append(args), height_prior_std=None)
    assert [c[0] for c in calls] == list(range(1, result.iterations + 1))
    assert calls[-1][1] < calls[0][1]
    assert result.cost_history == [c[1] for c in calls]
    assert calls[-1][2] <= 1e-12


def test_unknown_noise_is_estimated_from_the_residuals(unequal_plans):
    plan = unequal_plans['nominal']
    true = perturbed(NOMINAL)
    initial = NOMINAL.replace(d01=true.d0[0])
    readings = readings_of(true, plan, 3e-7, np.random.default_rng(11))
    known = calibrate(readings, initial, fixed=['d01'], noise_std=3e-7)
    estimated = calibrate(readings, initial, fixed=['d01'])
    assert known.success and estimated.success
    # Same estimate (same weights), std devs agree within the chi-square's sampling spread.
    assert np.max(np.abs(known.parameters.as_vector() - estimated.parameters.as_vector())) < 1e-12
    free = [PARAMETER_NAMES.index(n) for n in known.free]
    ratio = estimated.std_dev[free] / known.std_dev[free]
    assert np.all((ratio > 0.7) & (ratio < 1.3)) and np.ptp(ratio) < 1e-9


def test_errors_in_variables_weighting_uses_the_locked_sensitivity():
    true = perturbed(NOMINAL)
    plan = paper_plan(NOMINAL)
    weighted = calibrate(readings_of(true, plan), NOMINAL, noise_std=1e-6,
                         height_prior_std=None)
    # Noise-free data: the weights change the statistics, not the (exact) solution.
    assert np.max(np.abs(weighted.parameters.as_vector() - true.as_vector())) <= 1e-10
    assert np.all(np.isfinite(weighted.std_dev))


def test_too_few_readings_is_refused():
    readings = readings_of(NOMINAL, paper_plan(NOMINAL))[:11]
    with pytest.raises(CalibrationError, match='11 readings .* 12 free parameters'):
        calibrate(readings, NOMINAL, height_prior_std=None)
    # Holding the common height leaves 11 coordinates to fit.
    with pytest.raises(CalibrationError, match='10 readings .* 11 free parameters'):
        calibrate(readings[:10], NOMINAL)
    result = calibrate(readings, NOMINAL.replace(d01=0.1), fixed=['d01'])   # 11 for 11 is fine
    assert result.readings_used == 11


def test_unproducible_readings_are_named():
    readings = readings_of(NOMINAL, paper_plan(NOMINAL))
    readings[4] = Reading(1, [0.60, 0.9, 0.60])       # locked far beyond reach
    # Not an exception: the fit runs with a flat residual there, and the result names it (with
    # 12 readings for 12 parameters it cannot be set aside).
    result = calibrate(readings, NOMINAL)
    assert not result.success
    assert 'readings [4] cannot be produced' in result.message
    assert 'could not be set aside' in result.message


def test_gross_outlier_is_set_aside_by_name(unequal_plans):
    plan = unequal_plans['nominal']
    true = perturbed(NOMINAL)
    readings = readings_of(true, plan, 1e-6, np.random.default_rng(1))
    clean = calibrate(readings, NOMINAL, noise_std=1e-6)
    q = readings[7].q.copy()
    q[readings[7].released] += 2e-3
    readings[7] = Reading(readings[7].released, q)
    for noise_std in (1e-6, None):       # given, or estimated robustly from the residuals
        result = calibrate(readings, NOMINAL, noise_std=noise_std)
        assert result.success, result.message
        assert [index for index, _ in result.excluded] == [7]
        assert abs(result.excluded[0][1] + 2e-3) < 1e-4          # its residual, m
        assert 'readings [7] set aside as gross errors' in result.message
        assert result.readings_used == len(readings) - 1
        # The fit is that of the clean readings without reading 7: far below the 2 mm error.
        assert np.max(np.abs(result.parameters.as_vector()
                             - clean.parameters.as_vector())) < 1e-4


def test_non_convergence_is_reported():
    readings = readings_of(perturbed(NOMINAL), paper_plan(NOMINAL))
    result = calibrate(readings, NOMINAL, max_iterations=1)
    assert not result.success
    assert 'did not converge' in result.message


def test_ill_conditioning_is_warned_with_the_weak_combination():
    result = calibrate(readings_of(perturbed(NOMINAL), paper_plan(NOMINAL)), NOMINAL,
                       noise_std=1e-6, height_prior_std=None)
    assert result.condition_number > 1e4
    warning = next(w for w in result.warnings if 'ill-conditioned' in w)
    top = np.argsort(-np.abs(result.weak_direction))[:4]
    assert all(PARAMETER_NAMES[i] in warning for i in top)
    assert np.isclose(np.linalg.norm(result.weak_direction), 1.0)


def test_rank_deficient_problem_fails_naming_the_undetermined_combination():
    repeated = Plan(np.zeros(12, dtype=int), np.tile([[0.25, 0.26]], (12, 1)))
    readings = readings_of(perturbed(NOMINAL), repeated, 1e-6, np.random.default_rng(0))
    result = calibrate(readings, NOMINAL, noise_std=1e-6)
    assert not result.success
    assert result.message.startswith('rank-deficient problem')
    top = np.argsort(-np.abs(result.weak_direction))[:4]
    assert all(PARAMETER_NAMES[i] in result.message for i in top)
    assert np.all(np.isinf(result.std_dev))


def test_bad_arguments_name_the_problem():
    readings = readings_of(NOMINAL, paper_plan(NOMINAL))
    with pytest.raises(ValueError, match="unknown parameter 'gama1'"):
        calibrate(readings, NOMINAL, fixed=['gama1'])
    with pytest.raises(CalibrationError, match='prior d01: value must be finite and std > 0'):
        calibrate(readings, NOMINAL, priors={'d01': (0.1, 0.0)})
    with pytest.raises(CalibrationError, match='noise_std'):
        calibrate(readings, NOMINAL, noise_std=-1.0)
    with pytest.raises(CalibrationError, match='reading 2: reading q must have 3 entries'):
        calibrate(readings[:2] + [(0, [0.1, 0.2])] + readings[3:], NOMINAL)


def test_load_references(tmp_path):
    good = tmp_path / 'refs.yaml'
    good.write_text('priors:\n  d01: {value: 0.102, std: 1.0e-6}\n'
                    'heights:\n  - {q: [0.25, 0.26, 0.27], z: 0.39, std: 2.0e-6}\n')
    priors, heights = load_references(good)
    assert priors == {'d01': (0.102, 1e-6)}
    assert heights[0].z == 0.39 and heights[0].q.tolist() == [0.25, 0.26, 0.27]
    for text, message in [('priors:\n  dd1: {value: 1, std: 1}\n', 'priors.dd1'),
                          ('heights:\n  - {q: [1, 2], z: 0.3, std: 1e-6}\n', r'heights\[0\]'),
                          ('priors:\n  d01: {value: 1, std: -1}\n', 'std must be > 0'),
                          ('other: 1\n', 'expected a mapping')]:
        bad = tmp_path / 'bad.yaml'
        bad.write_text(text)
        with pytest.raises(ValueError, match=message):
            load_references(bad)
    with pytest.raises(ValueError, match='cannot read reference file'):
        load_references(tmp_path / 'missing.yaml')


def test_the_stopping_rule_leaves_the_fit_within_a_fraction_of_its_std(monkeypatch):
    """LM stops where the next step is below STEP_FRACTION std: a fit to the floor agrees."""
    import prs3_calibration.core.calibration as calibration_module
    true = perturbed(NOMINAL)
    candidates = fine_candidates('nominal')
    plan = grid_plan(candidates, 48)
    readings = readings_of(true, plan, 1e-6, np.random.default_rng(16))
    initial = NOMINAL.replace(d01=true.d0[0])
    quick = calibrate(readings, initial, fixed=['d01'], noise_std=1e-6)
    bound = calibration_module.STEP_FRACTION
    monkeypatch.setattr(calibration_module, 'STEP_FRACTION', 1e-7)
    monkeypatch.setattr(calibration_module, 'FLOOR_XTOL', 1e-15)
    tight = calibrate(readings, initial, fixed=['d01'], noise_std=1e-6)
    assert quick.success and tight.success
    assert quick.solver_status == calibration_module.STEP_CONVERGED    # the fit's own test
    free = [PARAMETER_NAMES.index(n) for n in quick.free]
    difference = np.abs(quick.parameters.as_vector() - tight.parameters.as_vector())[free]
    assert np.all(difference <= bound * tight.std_dev[free]), difference / tight.std_dev[free]
    assert quick.iterations < tight.iterations
