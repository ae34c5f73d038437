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
End to end in one process on the manufactured robot (errors beyond the 12 parameters).

The pipeline the nodes run, without DDS: the simulator's physics over a plan run (commanded
moves, releases) as one encoder stream, the streaming detector with the detector node's
parameter file, readings validated and stored in a dataset as the calibrator stores them (with
the peak fit's standard error), then the calibrator's model choice and solve (service layer),
from the nominal robot with no reference. Plan: the 36 distinct configurations of
config/extended_plan.yaml, one release each, which identify all 21 combinations of the
extended model (checked). The robot's motion is simulated once; the noisy run puts the encoder
model (1 um Gaussian noise, 0.1 um steps, fixed seed) on the same true trajectory.
"""

import functools

import numpy as np
from prs3_calibration.core.calibration import CalibrationError
from prs3_calibration.core.extended_model import EXTENDED_MODEL, load_parameters
from prs3_calibration.core.gauge import GAUGE_HELD, gauge_representative
from prs3_calibration.core.identifiability import identifiability
from prs3_calibration.core.model import KinematicParameters
from prs3_calibration.core.plan import Plan
from prs3_calibration.detection.detector import SingularityDetector
from prs3_calibration.detection.stream import detector_settings_from_yaml, split_stamp
from prs3_calibration.service.dataset import checked_reading, ReadingDataset
from prs3_calibration.service.model_choice import solve_model
from prs3_calibration.service.paths import config_file
from prs3_calibration.service.solve import solve, solve_settings
from prs3_calibration.simulation.plan_run import simulate_plan
from prs3_calibration.simulation.simulator import encoder_readings, ReleaseOutcome
import pytest
from scipy.stats import chi2

RATE_HZ = 1000.0
#: Indices of the 21 extended parameters the gauge convention leaves free (identifiable).
FREE = np.array([i for i, n in enumerate(EXTENDED_MODEL.parameter_names) if n not in GAUGE_HELD])


def manufactured():
    return load_parameters(config_file('manufactured_robot.yaml'))


def nominal():
    return KinematicParameters.from_yaml(config_file('nominal_robot.yaml'))


def distinct_plan():
    """Return the first release of each distinct configuration of the extended plan."""
    plan = Plan.from_yaml(config_file('extended_plan.yaml'))
    keys = np.column_stack([plan.released, np.round(plan.q_locked, 9)])
    _, first = np.unique(keys, axis=0, return_index=True)
    return plan.take(np.sort(first))


@functools.lru_cache(maxsize=None)
def true_stream():
    """Return (stamps s, true readings (N, 3) m, true peaks (R,) m) of the plan run."""
    segments = list(simulate_plan(manufactured(), distinct_plan(), rate_hz=RATE_HZ, seed=11))
    releases = [s.release for s in segments if s.kind == 'release']
    assert all(r is not None and r.outcome == ReleaseOutcome.PASSED_FOLD for r in releases)
    q = np.concatenate([s.q for s in segments])
    return np.arange(len(q)) / RATE_HZ, q, np.array([r.true_peak for r in releases])


def detected(stamps, q, **overrides):
    """Run the detector (the node's parameter file, plus `overrides`) over the stream."""
    _, settings = detector_settings_from_yaml(config_file('detector.yaml'))
    detector = SingularityDetector(joint_count=3, **dict(settings, **overrides))
    found = []
    for stamp, positions in zip(stamps.tolist(), q.tolist()):
        found.extend(detector.update(stamp, positions))
    return found


@functools.lru_cache(maxsize=None)
def noisy_found():
    """Return the detector's readings of the stream with 1 um noise and 0.1 um steps."""
    stamps, q_true, _ = true_stream()
    return tuple(detected(stamps, encoder_readings(q_true, 1e-7, 1e-6,
                                                   np.random.default_rng(2026))))


def stored(found, folder):
    """Store detector readings as the calibrator does; return the dataset's Readings."""
    dataset = ReadingDataset(folder / 'readings.jsonl')
    dataset.add_many([checked_reading(r.released, r.q, split_stamp(1, r.stamp), r.fit_rms,
                                      r.samples, peak_std=r.peak_std) for r in found])
    return ReadingDataset(folder / 'readings.jsonl').calibration_readings()


def aligned_error(result):
    """Return estimate - truth (36,) with the truth in the estimate's gauge (rad, m)."""
    truth = gauge_representative(manufactured(), reference=result.parameters)
    return result.parameters.as_vector() - truth.as_vector()


def test_the_plan_identifies_the_extended_model():
    report = identifiability(distinct_plan(), nominal(), model='extended')
    assert report.ok and report.identifiable == 21, report.summary()


def test_noisy_readings_flag_the_12_parameter_model_and_fit_the_extended_one(tmp_path):
    readings = stored(noisy_found(), tmp_path)
    assert len(readings) == len(distinct_plan())
    assert all(r.std is not None and r.std > 0.0 for r in readings)
    settings = solve_settings()      # precision: each reading's std, from the detector
    twelve, _ = solve_model(solve, readings, nominal(), settings, '12')
    assert twelve.adequate is False and not twelve.success, twelve.message
    assert "try the extended model (model='extended')" in twelve.message
    extended, _ = solve_model(solve, readings, nominal(), settings, 'extended')
    assert extended.success and extended.adequate, extended.message
    error = aligned_error(extended)
    np.testing.assert_allclose(np.delete(error, FREE), 0.0, atol=1e-12)
    std = extended.std_dev[FREE]
    # 21 identifiable combinations: each within 4 sigma (chance of any beyond: ~1e-3), and
    # jointly within the 99.9 % point of chi-square(21) in the reported covariance.
    normalised = error[FREE] / std
    assert np.all(np.abs(normalised) <= 4.0), dict(zip(
        np.array(EXTENDED_MODEL.parameter_names)[FREE], np.round(normalised, 2)))
    covariance = extended.covariance[np.ix_(FREE, FREE)]
    statistic = float(error[FREE] @ np.linalg.solve(covariance, error[FREE]))
    assert statistic <= chi2.ppf(0.999, len(FREE)), statistic


def test_noise_free_readings_recover_the_identifiable_geometry_to_1e_7(tmp_path):
    # What limits this run is the detector's peak fit on sampled data: a degree-4 polynomial
    # over the samples within fit_drop of the peak. The node's 0.2 mm window (sized to average
    # encoder noise) is biased by up to ~0.7 nm on these folds, and this plan's conditioning
    # (3.4e4) carries that to ~3e-7 in theta3; halving the window cuts the bias to ~0.15 nm
    # and the parameters to ~6e-8. Exact folds recover them to ~1e-13.
    stamps, q_true, true_peaks = true_stream()
    found = detected(stamps, q_true, fit_drop=1e-4)
    peaks = np.array([r.q[r.released] for r in found])
    assert len(found) == len(true_peaks)
    assert np.max(np.abs(peaks - true_peaks)) <= 0.3e-9
    readings = stored(found, tmp_path)
    result, _ = solve_model(solve, readings, nominal(), solve_settings(), 'extended')
    assert result.success, result.message
    error = aligned_error(result)
    worst = int(np.argmax(np.abs(error)))
    assert np.max(np.abs(error)) <= 1e-7, (EXTENDED_MODEL.parameter_names[worst], error[worst])


def test_a_homing_prior_on_d01_sets_the_extended_gauge_and_other_held_priors_are_refused(
        tmp_path):
    readings = stored(noisy_found(), tmp_path)
    d01 = float(manufactured().d0[0])
    homed = solve_settings(loaded=({'d01': (d01, 1e-7)}, []))
    result, _ = solve_model(solve, readings, nominal(), homed, 'extended')
    # Held at the homing value, not a residual row on a held parameter: the fit is as adequate
    # as without it (the same gauge-equivalent robot, up to the solver's tolerance).
    assert result.success and result.adequate, result.message
    assert result.parameters.d0[0] == d01
    free, _ = solve_model(solve, readings, nominal(), solve_settings(), 'extended')
    assert abs(result.chi2_per_dof - free.chi2_per_dof) <= 1e-6 * free.chi2_per_dof
    tilted = solve_settings(loaded=({'tilt1': (0.0, 1e-4)}, []))
    with pytest.raises(CalibrationError, match='tilt1'):
        solve_model(solve, readings, nominal(), tilted, 'extended')
