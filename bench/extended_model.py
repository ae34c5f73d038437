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
Benchmark the extended model on robots as built (docs/design.md section 8).

Robots: the simulated robot (config/simulated_robot.yaml, no errors beyond the 12 parameters)
and that robot with random per-branch errors beyond the 12 parameters (rail points and
platform joints +-L, revolute axis tilt and yaw +-A) at two scales, several robots each (seeds
fixed). Plan: config/extended_plan.yaml (150 releases). Per robot, calibrations from the
nominal robot:

- extended model, noise-free readings: gauge-aligned prediction error (model FK vs truth FK at
  the same encoder readings, spherical-joint centroid, after the best rigid motion);
- extended model, 1 um Gaussian noise on every encoder: gauge-aligned RMS, and its ratio to
  predict_accuracy's gauge-aligned figure;
- 12-parameter model (all 12 free) on the same noisy readings: gauge-aligned RMS, and
  whether its adequacy test (chi-square at the given noise) flags it as not fitting.

Then, per robot, both pose-error figures of core.pose_error for the two noisy calibrations,
absolute and gauge-aligned: the prediction error at the same readings (centroid x, y, z) and
the commanded-pose error (IDS of the model, FDS of the truth). Absolute figures are in the
frame each model states (the extended model's is its gauge convention's, not the truth's).

Speed: batched cold folds against tracing each release (same process), and the time of one
extended calibration from nominal on the plan's 150 readings.

Run from the repository root: ``python3 -m bench.extended_model [--quick] [--robots N]``.
"""

import argparse
from pathlib import Path
import statistics
import time

import numpy as np
from prs3_calibration.core.calibration import calibrate, Reading
from prs3_calibration.core.extended_model import ExtendedParameters
from prs3_calibration.core.model import KinematicParameters
from prs3_calibration.core.plan import Plan
from prs3_calibration.core.planning import predict_accuracy
from prs3_calibration.core.pose_error import pose_error
from prs3_calibration.core.singularity import solve_folds
from prs3_calibration.simulation.as_built import as_built

ROOT = Path(__file__).resolve().parents[1]
DEG = np.pi / 180.0
#: Error scales beyond the 12 parameters: (label, length m, angle rad).
SCALES = (('0.1 mm / 0.05 deg', 1e-4, 0.05 * DEG), ('0.3 mm / 0.2 deg', 3e-4, 0.2 * DEG))
NOISE = 1e-6


def readings_of(robot, plan, noise_std=0.0, rng=None):
    """Return the Readings of `robot` for `plan`, with Gaussian noise on all encoders (m)."""
    q = solve_folds(robot, plan.released, plan.q_locked).readings
    if noise_std:
        q = q + rng.normal(0.0, noise_std, size=q.shape)
    return [Reading(int(j), t) for j, t in zip(plan.released, q)]


def robots(count, seed):
    """Return [(label, robot)]: the simulated robot, then `count` as-built robots per scale."""
    simulated = KinematicParameters.from_yaml(ROOT / 'config' / 'simulated_robot.yaml')
    out = [('simulated (no extra errors)', ExtendedParameters.from_12(simulated))]
    rng = np.random.default_rng(seed)
    for label, length, angle in SCALES:
        out += [(label, as_built(simulated, rng, length, angle)) for _ in range(count)]
    return out


def speed(plan, robot, nominal, releases):
    """Print batched against one-by-one cold folds, and one extended calibration's time."""
    subset = plan.take(np.linspace(0, len(plan.released) - 1, releases).astype(int))
    start = time.perf_counter()
    traced = solve_folds(robot, subset.released, subset.q_locked, seed_neighbours=False)
    t_traced = time.perf_counter() - start
    start = time.perf_counter()
    batched = solve_folds(robot, subset.released, subset.q_locked)
    t_batched = time.perf_counter() - start
    agree = np.max(np.abs(traced.q_star - batched.q_star))
    print(f'cold folds, {releases} releases: traced one by one {t_traced:.2f} s, '
          f'batched {t_batched:.2f} s (ratio {t_traced / t_batched:.1f}x; folds agree to '
          f'{agree:.1e} m)')
    readings = readings_of(robot, plan)
    start, cpu = time.perf_counter(), time.process_time()
    result = calibrate(readings, nominal, model='extended', noise_std=NOISE)
    print(f'extended calibration from nominal, {len(readings)} readings: '
          f'{time.perf_counter() - start:.2f} s wall, {time.process_time() - cpu:.2f} s CPU '
          f'({result.iterations} iterations, success {result.success})')


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--quick', action='store_true',
                        help='one robot per scale and a smaller pose set (< 1 min)')
    parser.add_argument('--robots', type=int, default=5, help='robots per error scale')
    parser.add_argument('--seed', type=int, default=2026)
    args = parser.parse_args(argv)
    count = 1 if args.quick else args.robots
    plan = Plan.from_yaml(ROOT / 'config' / 'extended_plan.yaml')
    nominal = KinematicParameters.nominal()
    predicted = predict_accuracy(plan, nominal, NOISE, model='extended').position_rms_aligned
    print(f'plan: config/extended_plan.yaml, {len(plan.released)} releases; predicted '
          f'gauge-aligned RMS at {NOISE * 1e6:g} um noise: {predicted * 1e6:.2f} um')
    cases = robots(count, args.seed)
    speed(plan, cases[1][1], nominal, 30 if args.quick else len(plan.released))
    rng = np.random.default_rng(args.seed + 1)
    rows, figures = {}, []
    poses = 100 if args.quick else 300
    print(f'{"robot":28s} {"ext clean max":>14s} {"ext 1um RMS":>12s} {"ratio":>6s} '
          f'{"12-par RMS":>11s} 12-par adequacy')
    for label, truth in cases:
        clean = calibrate(readings_of(truth, plan), nominal, model='extended', noise_std=NOISE)
        noisy_readings = readings_of(truth, plan, NOISE, rng)
        noisy = calibrate(noisy_readings, nominal, model='extended', noise_std=NOISE)
        twelve = calibrate(noisy_readings, nominal, noise_std=NOISE)
        e_clean = pose_error(clean.parameters, truth, count=poses).prediction_max_position_aligned
        noisy_error = pose_error(noisy.parameters, truth, count=poses)
        twelve_error = pose_error(twelve.parameters, truth, count=poses)
        e_noisy = noisy_error.prediction_rms_position_aligned
        e_twelve = twelve_error.prediction_rms_position_aligned
        flagged = twelve.adequate is False
        rows.setdefault(label, []).append((e_clean, e_noisy, e_twelve, flagged))
        figures.append((label, noisy_error, twelve_error))
        print(f'{label:28s} {e_clean:14.1e} {e_noisy * 1e6:9.2f} um {e_noisy / predicted:6.2f} '
              f'{e_twelve * 1e6:8.2f} um {"inadequate" if flagged else "adequate"} '
              f'(extended: {"adequate" if noisy.adequate else "inadequate"})')
    print('summary per scale (median / worst):')
    for label, values in rows.items():
        clean, noisy, twelve, flagged = zip(*values)
        print(f'  {label:28s} clean max {max(clean):.1e} m; 1 um noise '
              f'{statistics.median(noisy) * 1e6:.2f} / {max(noisy) * 1e6:.2f} um (ratio to '
              f'predicted {statistics.median(noisy) / predicted:.2f}); 12-parameter '
              f'{statistics.median(twelve) * 1e6:.1f} / {max(twelve) * 1e6:.1f} um, flagged '
              f'inadequate {sum(flagged)} of {len(flagged)}')
    print_pose_figures(figures)


def print_pose_figures(figures):
    """Print both pose-error figures (RMS, um / mrad), absolute and aligned, per calibration."""
    print('pose error of the 1 um calibrations (RMS; prediction: centroid x, y, z at the same '
          'readings; commanded: IDS model, FDS truth; abs = frames as stated, aligned = best '
          'rigid motion):')
    print(f'  {"robot":28s} {"model":9s} {"pred abs":>10s} {"pred aligned":>13s} '
          f'{"orient aligned":>15s} {"cmd abs":>10s} {"cmd aligned":>12s} '
          f'{"orient aligned":>15s}')
    for label, *errors in figures:
        for name, e in zip(('extended', '12'), errors):
            print(f'  {label:28s} {name:9s} {e.prediction_rms_position * 1e6:7.2f} um '
                  f'{e.prediction_rms_position_aligned * 1e6:10.2f} um '
                  f'{e.prediction_rms_orientation_aligned * 1e3:10.4f} mrad '
                  f'{e.rms_position * 1e6:7.2f} um {e.rms_position_aligned * 1e6:9.2f} um '
                  f'{e.rms_orientation_aligned * 1e3:10.4f} mrad')


if __name__ == '__main__':
    main()
