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
Benchmark the calibration: speed against the paper's pipeline, and accuracy per plan.

1. Speed: a full 12-parameter calibration from nominal on noise-free readings of a perturbed
   robot, 12 readings (paper plan) and 75 (grid), against the paper's pipeline on the same data:
   singular readings by bisection (tol 1e-13) inside LM with a finite-difference Jacobian.
   The paper pipeline is run to completion on 12 readings; on 75 its time is measured per
   residual evaluation and multiplied by the evaluations it needs (printed as an estimate).
2. Accuracy: predicted and Monte-Carlo RMS platform position error of the paper plan, a grid
   and the optimal plan (N = 48), at 1 um and 10 um encoder noise, with and without d01 known.

Run from the repository root: ``python3 -m bench.calibration [--runs N] [--quick]``.
"""

import argparse
import time

import numpy as np
from prs3_calibration import (
    calibrate, candidate_configurations, grid_plan, KinematicParameters, optimal_plan,
    paper_plan, pose_error, predict_accuracy, Reading, singular_reading_bisection, solve_folds)
from prs3_calibration.core.planning import workspace
from scipy.optimize import least_squares

DEG = np.pi / 180.0
PERTURBATION = np.array([0.3 * DEG, -0.2 * DEG, 1.5e-3, 2e-3, -1.5e-3, 1e-3,
                         0.3 * DEG, -0.2 * DEG, 0.25 * DEG, 2e-3, -1e-3, 1.5e-3])


def readings_of(robot, plan, noise_std=0.0, rng=None):
    """Return the Readings of `robot` for `plan`, with Gaussian noise on all encoders (m)."""
    q = solve_folds(robot, plan.released, plan.q_locked).readings
    if noise_std:
        q = q + rng.normal(0.0, noise_std, size=q.shape)
    return [Reading(int(j), t) for j, t in zip(plan.released, q)]


class PaperPipeline:
    """The paper's identification: bisection singular readings, finite-difference LM."""

    def __init__(self, readings):
        self.readings = readings
        self.evaluations = 0
        self.seconds = 0.0

    def residuals(self, k):
        start = time.perf_counter()
        params = KinematicParameters.from_vector(k)
        out = np.array([singular_reading_bisection(params, r.released, r.q_locked) - r.value
                        for r in self.readings])
        self.evaluations += 1
        self.seconds += time.perf_counter() - start
        return out

    def solve(self, initial):
        return least_squares(self.residuals, initial.as_vector(), method='lm', jac='2-point',
                             x_scale='jac', ftol=1e-15, xtol=1e-15, gtol=1e-15)


def speed(nominal, true, plans):
    """Print the calibration speed table; return the ratios."""
    print('\n== Speed: 12-parameter calibration from nominal, noise-free readings ==')
    print(f'{"readings":>8} {"method":<28} {"wall s":>9} {"iters/evals":>12} '
          f'{"max error":>10}')
    for name, plan in plans.items():
        readings = readings_of(true, plan)
        start = time.perf_counter()
        result = calibrate(readings, nominal)
        ours = time.perf_counter() - start
        ours_error = np.max(np.abs(result.parameters.as_vector() - true.as_vector()))
        print(f'{len(plan):>8} {"fold solve + envelope LM":<28} {ours:>9.3f} '
              f'{result.iterations:>12} {ours_error:>10.1e}')
        pipeline = PaperPipeline(readings)
        if len(plan) <= 12:
            start = time.perf_counter()
            solution = pipeline.solve(nominal)
            theirs = time.perf_counter() - start
            label, theirs_error = 'paper: bisection + FD-LM', np.max(
                np.abs(solution.x - true.as_vector()))
            evaluations = pipeline.evaluations
        else:
            # One evaluation measured; the evaluation count is taken from the 12-reading run.
            pipeline.residuals(nominal.as_vector())
            evaluations = speed.paper_evaluations
            theirs = pipeline.seconds * evaluations
            label, theirs_error = 'paper (estimated)', float('nan')
        speed.paper_evaluations = evaluations
        print(f'{len(plan):>8} {label:<28} {theirs:>9.3f} {evaluations:>12} '
              f'{theirs_error:>10.1e}')
        print(f'{"":>8} ratio paper / ours = {theirs / ours:.0f}x (target >= 100x)'
              + ('' if len(plan) <= 12 else f'; ours {ours:.2f} s (target < 1 s)'))


def accuracy(nominal, true, runs, noises, seed=0):
    """Print predicted and Monte-Carlo pose errors per plan, noise and reference."""
    candidates = candidate_configurations(nominal)
    space = workspace(nominal)
    plans = {'paper (12)': paper_plan(nominal),
             'grid (48)': grid_plan(candidates, 48),
             'optimal (48)': optimal_plan(nominal, 48, 1e-6, fixed=('d01',),
                                          candidates=candidates, space=space)}
    before = pose_error(nominal, true).rms_position
    print(f'\n== Accuracy: RMS platform position error over the working space, {runs} runs ==')
    print(f'uncalibrated (nominal model): {before * 1e6:.0f} um')
    print(f'{"plan":<14} {"noise":>6} {"reference":<10} {"predicted um":>13} '
          f'{"Monte Carlo um":>15} {"failed":>7}')
    print('(failed: runs whose fit failed or whose model cannot command the working space)')
    rng = np.random.default_rng(seed)
    for name, plan in plans.items():
        for noise in noises:
            for fixed in ((), ('d01',)):
                predicted = predict_accuracy(plan, nominal, noise, fixed=fixed,
                                             space=space).position_rms
                initial = nominal.replace(d01=true.d0[0]) if fixed else nominal
                errors, failed = [], 0
                for _ in range(runs):
                    try:
                        result = calibrate(readings_of(true, plan, noise, rng), initial,
                                           fixed=fixed, noise_std=noise)
                        failed += not result.success
                        errors.append(pose_error(result.parameters, true).rms_position)
                    except ValueError:     # no result, or a model too wrong to command poses
                        failed += 1
                mc = np.sqrt(np.mean(np.square(errors))) if errors else float('nan')
                print(f'{name:<14} {noise * 1e6:>4.0f}um {"d01 known" if fixed else "none":<10} '
                      f'{predicted * 1e6:>13.1f} {mc * 1e6:>15.1f} {failed:>7}')


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--runs', type=int, default=20, help='Monte-Carlo runs per cell')
    parser.add_argument('--quick', action='store_true', help='skip the accuracy table')
    args = parser.parse_args()
    nominal = KinematicParameters.nominal()
    true = KinematicParameters.from_vector(nominal.as_vector() + PERTURBATION)
    candidates = candidate_configurations(nominal, step=0.015)
    speed(nominal, true, {'paper': paper_plan(nominal), 'grid': grid_plan(candidates, 75)})
    if not args.quick:
        accuracy(nominal, true, args.runs, (1e-6, 1e-5))


if __name__ == '__main__':
    main()
