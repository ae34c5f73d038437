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
Benchmark the calibration's cost against the number of readings, and the optimal plan's.

Calibration from nominal (d01 held at the true value, 1 um encoder noise) of a robot that
matches the 12-parameter model (bench.calibration's perturbation), on the first N releases of
one random feasible plan, N = 12, 48, 150, 500, 1000 (``--quick``: 12, 48, 150, and only one
residual evaluation of the paper pipeline, whose whole fit takes minutes). Each calibration
runs ``--repeats`` times from a cold start (no cached geometry), every size in turn within a
repeat, and the median CPU run is reported: on a shared machine single runs vary by 2x, and
its speed drifts over minutes. Printed per N: wall and CPU seconds of calibrate(); the ratio
against (a) the paper's pipeline (bisection + finite-difference LM,
bench.calibration.PaperPipeline) run on its own 12-reading plan (noise-free, 12 free
parameters), and (b) a plain scipy least_squares(method='trf') with the analytic envelope
Jacobian and no diagnostics, run here on the same readings with one BLAS thread; the share of
calibrate() spent in diagnostics (screening, covariance, adequacy: _Screen,
_set_aside_gross_errors, _summarise); and the growth of the CPU time per doubling of N.
Targets: 48 readings <= 50 ms, 1000 <= 0.5 s, growth <= 2x per doubling, diagnostics <= 20 %.
Then the optimal 48-release plan (``prs3-calib plan --count 48``: candidates, working space,
selection), target <= 5 s CPU.

Run from the repository root: ``python3 -m bench.calibration_speed [--quick]``.
"""

import argparse
import math
import time

from bench.calibration import PaperPipeline, PERTURBATION, readings_of
import numpy as np
from prs3_calibration import calibrate, KinematicParameters, paper_plan, Plan, solve_folds
import prs3_calibration.core.calibration as calibration_module
from prs3_calibration.core.calibration import UNPRODUCIBLE_RESIDUAL
import prs3_calibration.core.kinematics as kinematics
from prs3_calibration.core.planning import (
    candidate_configurations, LOCK_BAND, optimal_plan, workspace)
from prs3_calibration.core.threads import one_blas_thread
from scipy.optimize import least_squares

NOISE = 1e-6
FIXED = ('d01',)
SIZES = (12, 48, 150, 500, 1000)
QUICK_SIZES = (12, 48, 150)
DIAGNOSTICS = ('_Screen', '_set_aside_gross_errors', '_summarise')


class Clock:
    """Wall and CPU seconds of a block."""

    def __enter__(self):
        self.wall, self.cpu = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc):
        self.wall = time.perf_counter() - self.wall
        self.cpu = time.process_time() - self.cpu


class DiagnosticsTimer:
    """Accumulate the CPU seconds calibrate() spends in its diagnostic functions."""

    def __init__(self):
        self.seconds = 0.0
        self.depth = 0
        self.originals = {name: getattr(calibration_module, name) for name in DIAGNOSTICS}

    def wrap(self, function):
        def timed(*args, **kwargs):
            self.depth += 1
            start = time.process_time()
            try:
                return function(*args, **kwargs)
            finally:
                self.depth -= 1
                if self.depth == 0:     # nested diagnostics are counted once
                    self.seconds += time.process_time() - start
        return timed

    def __enter__(self):
        for name, function in self.originals.items():
            setattr(calibration_module, name, self.wrap(function))
        return self

    def __exit__(self, *exc):
        for name, function in self.originals.items():
            setattr(calibration_module, name, function)


def random_plan(nominal, true, count, rng):
    """Return `count` random releases in the lock band that both robots can produce."""
    released, q_locked = np.zeros(0, int), np.zeros((0, 2))
    while released.size < count:
        joints = rng.integers(0, 3, size=2 * count)
        levels = rng.uniform(*LOCK_BAND, size=(2 * count, 2))
        ok = (solve_folds(nominal, joints, levels, allow_invalid=True).valid
              & solve_folds(true, joints, levels, allow_invalid=True).valid)
        released = np.concatenate([released, joints[ok]])
        q_locked = np.vstack([q_locked, levels[ok]])
    return Plan(released[:count], q_locked[:count])


@one_blas_thread
def plain_trf(readings, initial):
    """
    Fit the free parameters by scipy trf with the analytic envelope Jacobian, no extras.

    With one BLAS thread, as calibrate(): BLAS worker threads left spinning by a multi-threaded
    baseline would be counted in the CPU time of the calibration timed after it.
    """
    released = np.array([r.released for r in readings])
    q_locked = np.array([r.q_locked for r in readings])
    measured = np.array([r.value for r in readings])
    free = [i for i, name in enumerate(initial.model.parameter_names) if name not in FIXED]
    k0 = initial.as_vector()
    state = {'folds': None}

    def folds_at(x):
        k = k0.copy()
        k[free] = x
        state['folds'] = solve_folds(KinematicParameters.from_vector(k), released, q_locked,
                                     warm=state['folds'], allow_invalid=True)
        return state['folds']

    # A trial step can leave a release without a fold (its start outside the working mode):
    # a large flat residual there, as in calibrate(), so that trf steps back.
    def fun(x):
        folds = folds_at(x)
        return np.where(folds.valid, folds.q_star - measured, UNPRODUCIBLE_RESIDUAL) / NOISE

    def jac(x):
        folds = folds_at(x)
        return np.where(folds.valid[:, None], folds.dq_dk[:, free], 0.0) / NOISE

    return least_squares(fun, k0[free], jac=jac, method='trf', x_scale='jac')


def timed_run(function):
    """Return (result, Clock, diagnostics share) of one run from a cold start."""
    # Each run starts cold: no geometry (or its Jacobian) cached from an earlier one.
    kinematics._cached_geometry.cache_clear()
    with DiagnosticsTimer() as diagnostics, Clock() as clock:
        result = function()
    return result, clock, diagnostics.seconds / max(clock.cpu, 1e-12)


def median_run(runs):
    """Return the (result, Clock, share) of `runs` with the median CPU time."""
    return sorted(runs, key=lambda run: run[1].cpu)[len(runs) // 2]


def calibration_rows(nominal, true, sizes, rng, repeats):
    """
    Time calibrate() and the plain trf on each size (median of `repeats`); return rows.

    The sizes are nested (each plan the first N releases of one random plan), and each repeat
    runs every size in turn, so the growth between sizes compares the same readings under the
    same machine conditions (this VM's speed drifts over minutes).
    """
    initial = nominal.replace(d01=true.d0[0])
    everything = readings_of(true, random_plan(nominal, true, max(sizes), rng), NOISE, rng)
    runs = {count: ([], []) for count in sizes}
    for _ in range(repeats):
        for count in sizes:
            readings = everything[:count]
            ours, plain = runs[count]
            ours.append(timed_run(
                lambda: calibrate(readings, initial, fixed=FIXED, noise_std=NOISE)))
            plain.append(timed_run(lambda: plain_trf(readings, initial)))
    rows = []
    free = [i for i, n in enumerate(nominal.model.parameter_names) if n not in FIXED]
    for count in sizes:
        result, ours, share = median_run(runs[count][0])
        reference, plain, _ = median_run(runs[count][1])
        agreement = np.max(np.abs(result.parameters.as_vector()[free] - reference.x))
        rows.append({'count': count, 'ours': ours, 'plain': plain,
                     'iterations': result.iterations, 'success': result.success,
                     'diagnostics': share, 'agreement': agreement})
    return rows


def paper_seconds(nominal, true, full):
    """
    Return (Clock, label) of the paper's pipeline from nominal on its own noise-free plan.

    `full`: the whole fit (minutes); else one residual evaluation, a lower bound of it.
    """
    readings = readings_of(true, paper_plan(nominal))   # its setting: 12 free, exact data
    pipeline = PaperPipeline(readings)
    with Clock() as clock:
        if full:
            pipeline.solve(nominal)
        else:
            pipeline.residuals(nominal.as_vector())
    return clock, 'whole fit' if full else 'ONE residual evaluation only (lower bound)'


def print_calibration(rows, paper, label):
    """Print the calibration table."""
    print('\n== Calibration from nominal: 1 um noise, d01 held, robot matching the model ==')
    print(f'paper pipeline (bisection + FD-LM, 12 free, noise-free paper plan of 12), {label}: '
          f'wall {paper.wall:.2f} s, CPU {paper.cpu:.2f} s')
    print(f'{"N":>5} {"wall s":>8} {"CPU s":>8} {"iters":>5} {"ok":>3} {"paper/ours":>10} '
          f'{"plain trf CPU s":>15} {"ours/plain":>10} {"diag %":>6} {"growth":>7} '
          f'{"|ours-trf|":>10}')
    previous = None
    for row in rows:
        growth = ''
        if previous is not None:
            doublings = math.log2(row['count'] / previous['count'])
            growth = f'{(row["ours"].cpu / previous["ours"].cpu) ** (1 / doublings):.2f}x'
        print(f'{row["count"]:>5} {row["ours"].wall:>8.3f} {row["ours"].cpu:>8.3f} '
              f'{row["iterations"]:>5} {"y" if row["success"] else "n":>3} '
              f'{paper.cpu / row["ours"].cpu:>10.1f} {row["plain"].cpu:>15.3f} '
              f'{row["ours"].cpu / row["plain"].cpu:>10.2f} {100 * row["diagnostics"]:>6.1f} '
              f'{growth:>7} {row["agreement"]:>10.1e}')
        previous = row
    print('(paper/ours: CPU of the paper pipeline (12 readings) over ours on N; growth: CPU '
          'ratio per doubling of N; |ours-trf|: largest parameter difference, m or rad)')
    by_count = {row['count']: row for row in rows}
    for count, target in ((48, 0.05), (1000, 0.5)):
        if count in by_count:
            cpu, wall = by_count[count]['ours'].cpu, by_count[count]['ours'].wall
            print(f'target N={count} <= {target} s: CPU {cpu:.3f} s (wall {wall:.3f} s), ratio '
                  f'to target {cpu / target:.2f}: ' + ('met' if cpu <= target else 'NOT met'))
    growths = [(b['ours'].cpu / a['ours'].cpu) ** (1 / math.log2(b['count'] / a['count']))
               for a, b in zip(rows, rows[1:])]
    if growths:
        print(f'target growth <= 2x per doubling: worst {max(growths):.2f}x '
              + ('met' if max(growths) <= 2.0 else 'NOT met'))
    worst = max(row['diagnostics'] for row in rows)
    print(f'target diagnostics <= 20 %: worst {100 * worst:.1f} % '
          + ('met' if worst <= 0.2 else 'NOT met'))


def print_plan(nominal):
    """Time the optimal 48-release plan as `prs3-calib plan --count 48` builds it."""
    print('\n== Optimal plan, 48 releases (prs3-calib plan --count 48) ==')
    with Clock() as candidates_clock:
        candidates = candidate_configurations(nominal)
    with Clock() as space_clock:
        space = workspace(nominal)
    with Clock() as select_clock:
        optimal_plan(nominal, 48, NOISE, fixed=FIXED, candidates=candidates, space=space)
    total = candidates_clock.cpu + space_clock.cpu + select_clock.cpu
    wall = candidates_clock.wall + space_clock.wall + select_clock.wall
    print(f'candidates ({len(candidates)}): CPU {candidates_clock.cpu:.2f} s; working space: '
          f'{space_clock.cpu:.2f} s; selection: {select_clock.cpu:.2f} s; total CPU '
          f'{total:.2f} s, wall {wall:.2f} s (target <= 5 s CPU: '
          + ('met' if total <= 5.0 else 'NOT met') + f'; ratio to target {total / 5.0:.2f})')


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--quick', action='store_true',
                        help='sizes 12, 48, 150 only, one paper residual evaluation (< 1 min)')
    parser.add_argument('--seed', type=int, default=0, help='random seed')
    parser.add_argument('--repeats', type=int, default=5,
                        help='runs per size; the median CPU time is reported (default 5)')
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    nominal = KinematicParameters.nominal()
    true = KinematicParameters.from_vector(nominal.as_vector() + PERTURBATION)
    sizes = QUICK_SIZES if args.quick else SIZES
    paper, label = paper_seconds(nominal, true, not args.quick)
    print_calibration(calibration_rows(nominal, true, sizes, rng, args.repeats), paper, label)
    print_plan(nominal)


if __name__ == '__main__':
    main()
