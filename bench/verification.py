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
Benchmark the verification: detection and false-alarm rates on the simulated robot.

Robot: config/simulated_robot.yaml, which matches the 12-parameter model (no errors beyond it).
Each calibration: the default plan's 48 readings (exact folds + 1 um Gaussian noise on all three
encoders), solved from nominal with d01 known (homing prior, 0.1 um), noise 1 um; the gauge needs
no alignment (d01 fixes the height). Then :func:`verification_plan` picks <= 9 releases (among
the default plan's 16 distinct releases) to detect each single change of the acceptance figures
(5 um in l1-l3 or d01-d03, 0.002 deg in gamma1-gamma3) with probability 0.99 at a 1 % false-alarm
rate. Trials: the robot, changed or not, gives exact readings of that plan plus fresh 1 um noise;
:func:`verify` decides. Printed: the rate of "drifted" per case against the predicted one, and
the rate of "still valid" for the unchanged robot; the targets are >= 95 % for both.

Run from the repository root: ``python3 -m bench.verification [--quick] [--trials N]
[--calibrations N] [--seed S]``. ``--quick`` (1 calibration, 40 trials per case) runs in under a
minute on an idle core.
"""

import argparse
import time

import numpy as np
from prs3_calibration.core.calibration import calibrate
from prs3_calibration.core.model import KinematicParameters
from prs3_calibration.core.plan import Plan
from prs3_calibration.core.planning import workspace
from prs3_calibration.core.readings import Reading
from prs3_calibration.core.singularity import solve_folds
from prs3_calibration.core.verification import (
    DEFAULT_FALSE_ALARM_RATE, reference_changes, verification_plan, verify)
from prs3_calibration.service.paths import config_file

NOISE_STD = 1e-6
HOMING_STD = 1e-7
TARGET = 0.95


def noisy_readings(robot, plan, rng):
    """Return the Readings of `robot` for `plan` with NOISE_STD on every encoder."""
    q = solve_folds(robot, plan.released, plan.q_locked).readings
    q = q + rng.normal(0.0, NOISE_STD, q.shape)
    return [Reading(int(j), triple) for j, triple in zip(plan.released, q)]


def distinct(plan):
    """Return the distinct releases of `plan` (a Plan)."""
    seen, keep = set(), []
    for index, (released, locked) in enumerate(plan):
        key = (int(released), *np.round(np.asarray(locked, float), 9))
        if key not in seen:
            seen.add(key)
            keep.append(index)
    return plan.take(keep)


def one_calibration(robot, nominal, plan, rng):
    """Return the CalibrationResult of `plan`'s noisy readings of `robot` (d01 homed)."""
    result = calibrate(noisy_readings(robot, plan, rng), nominal,
                       priors={'d01': (float(robot.d0[0]), HOMING_STD)}, noise_std=NOISE_STD)
    if not result.success:
        raise RuntimeError(f'calibration failed: {result.message}')
    return result


def trials(calibrated, covariance, robot, check, count, rng, space):
    """Return the fraction of `count` verifications of `robot` on plan `check` that say drifted."""
    exact = solve_folds(robot, check.released, check.q_locked).readings
    warm = solve_folds(calibrated, check.released, check.q_locked)
    drifted = 0
    for _ in range(count):
        q = exact + rng.normal(0.0, NOISE_STD, exact.shape)
        readings = [Reading(int(j), triple) for j, triple in zip(check.released, q)]
        drifted += verify(calibrated, covariance, readings, NOISE_STD, space=space,
                          warm=warm).drifted
    return drifted / count


def main(argv=None):
    """Run the benchmark; print the table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[1])
    parser.add_argument('--quick', action='store_true', help='1 calibration, 40 trials per case')
    parser.add_argument('--trials', type=int, default=400, help='trials per case (default 400)')
    parser.add_argument('--calibrations', type=int, default=3,
                        help='independent calibrations (default 3)')
    parser.add_argument('--seed', type=int, default=2026, help='seed (default 2026)')
    args = parser.parse_args(argv)
    count, calibrations = (40, 1) if args.quick else (args.trials, args.calibrations)
    robot = KinematicParameters.from_yaml(config_file('simulated_robot.yaml'))
    nominal = KinematicParameters.from_yaml(config_file('nominal_robot.yaml'))
    plan = Plan.from_yaml(config_file('demo_plan.yaml'))
    candidates = distinct(plan)
    changes = reference_changes()
    rng = np.random.default_rng(args.seed)
    start = time.perf_counter()
    print(f'simulated robot (matches the model), {NOISE_STD * 1e6:g} um encoder noise, d01 '
          f'homed; {calibrations} calibration(s) x {count} trials per case; false-alarm rate '
          f'{DEFAULT_FALSE_ALARM_RATE:.0%}')
    table = {label: [] for label in ['unchanged', *changes]}
    predicted = {label: [] for label in changes}
    sizes = []
    for n in range(calibrations):
        result = one_calibration(robot, nominal, plan, rng)
        calibrated = result.parameters
        space = workspace(calibrated)
        proposal = verification_plan(calibrated, result.covariance, NOISE_STD, changes,
                                     candidates=candidates)
        check = proposal.plan
        sizes.append(len(check))
        print(f'calibration {n + 1}: RMS residual {result.rms_residual * 1e6:.2f} um; '
              f'verification plan {len(check)} releases (reached: {proposal.reached})',
              flush=True)
        table['unchanged'].append(
            trials(calibrated, result.covariance, robot, check, count, rng, space))
        for label, step in changes.items():
            changed = KinematicParameters.from_vector(robot.as_vector() + step)
            table[label].append(
                trials(calibrated, result.covariance, changed, check, count, rng, space))
            predicted[label].append(proposal.detection[label])
    print(f'\n{"case":<18} {"drifted":>8} {"predicted":>9} {"reported valid":>15} '
          f'{"target":>7}')
    ok = True
    for label, rates in table.items():
        rate = float(np.mean(rates))
        if label == 'unchanged':
            valid = 1.0 - rate
            ok &= valid >= TARGET
            print(f'{label:<18} {rate:8.3f} {DEFAULT_FALSE_ALARM_RATE:9.3f} {valid:15.3f} '
                  f'{">= 0.95":>7}')
        else:
            ok &= rate >= TARGET
            print(f'{label:<18} {rate:8.3f} {float(np.mean(predicted[label])):9.3f} '
                  f'{"":>15} {">= 0.95":>7}')
    print(f'\nreleases per verification: {sizes} (<= 9 asked); all targets met: {ok}; '
          f'{time.perf_counter() - start:.0f} s')
    return 0 if ok else 1


if __name__ == '__main__':
    raise SystemExit(main())
