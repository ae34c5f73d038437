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
Time singular readings: the fold solve (cold and warm) against the paper's bisection, and the FDS.

All in one run on the nominal robot, over releases with unequal locks in the reading band:

- cold fold solve (working-branch tracing included), single and batched;
- warm-started fold solve as inside LM: from the folds of parameters 1e-4 (m, rad) away,
  single and a batch of 100 readings with their derivatives;
- the bisection baseline at the tolerance where its accuracy is closest to the fold solve's;
  both errors are measured against an extended-precision (np.longdouble) solve of the fold
  equations, written here from docs/design.md 2-3;
- the FDS, single and batched.

Times are medians of repeated runs (time.perf_counter). Printed ratios against the bisection run
in this process, with its targets: warm >= 30x, cold >= 1x, warm batch of 100 with
derivatives < 50 ms. Run from the repository root: ``python3 -m bench.singular``.
"""

import argparse
import statistics
import time

from bench.extended_precision import extended_precision_fold
import numpy as np
from prs3_calibration import (
    forward_kinematics, KinematicParameters, singular_reading, singular_reading_bisection,
    solve_folds)

BAND = (0.22, 0.31)
PERTURBATION = 1e-4
BISECTION_TOLERANCES = (1e-12, 1e-13, 1e-14, 1e-15, 1e-16)


def releases(count, seed=0):
    """Return (released (N,), q_locked (N, 2) m): every joint in turn, locks 5-50 mm apart."""
    rng = np.random.default_rng(seed)
    locks = []
    while len(locks) < count:
        pair = rng.uniform(*BAND, 2)
        if 0.005 <= abs(pair[0] - pair[1]) <= 0.05:
            locks.append(pair)
    return np.arange(count) % 3, np.array(locks)


def median_time(function, repeats):
    """Return the median wall time (s) of `repeats` calls of `function`."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def per_reading(function, items, repeats):
    """Return the median over `items` of the median time (s) of function(item)."""
    return statistics.median(median_time(lambda: function(item), repeats) for item in items)


def reference_reading(params, released, q_locked, lam, q_released):
    """Return the singular reading (np.longdouble, m), a fold polished in extended precision."""
    return extended_precision_fold(params, released, q_locked, lam, q_released)[0][3]


def max_error(values, reference):
    """Return max |values - reference| (m), the difference taken in extended precision."""
    return float(np.max(np.abs(np.asarray(values, dtype=np.longdouble) - reference)))


# -- the run --------------------------------------------------------------------------------------
def main(argv=None):
    """Run the benchmark and print the table and the ratios."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--repeats', type=int, default=5, help='timed repeats (median)')
    parser.add_argument('--bisection-readings', type=int, default=12,
                        help='readings timed with the (slow) bisection')
    args = parser.parse_args(argv)

    previous = KinematicParameters.nominal()
    rng = np.random.default_rng(1)
    current = KinematicParameters.from_vector(
        previous.as_vector() + rng.uniform(-PERTURBATION, PERTURBATION, 12))
    released, q_locked = releases(100)
    items = list(zip(released.tolist(), q_locked))
    few = items[:args.bisection_readings]

    # Accuracy against the extended-precision reference.
    cold = solve_folds(current, released, q_locked)
    prior = solve_folds(previous, released, q_locked)
    warm = solve_folds(current, released, q_locked, warm=prior)
    if np.any(warm.cold):
        raise SystemExit(f'{np.count_nonzero(warm.cold)} warm solves fell back to tracing')
    reference = np.array([reference_reading(current, i, locks, lam, q)
                          for (i, locks), lam, q in zip(items, cold.lam, cold.q_star)])
    fold_error = max(max_error(cold.q_star, reference), max_error(warm.q_star, reference))
    sweep = []
    for tol in BISECTION_TOLERANCES:
        values = [singular_reading_bisection(current, i, locks, tol=tol) for i, locks in few]
        sweep.append((tol, max_error(values, reference[:len(few)])))
    # The cheapest tolerance within 1.5x of the bisection's best accuracy (or of the fold's).
    best = min(error for _, error in sweep)
    goal = max(fold_error, best)
    tol, bisection_error = next((t, e) for t, e in sweep if e <= 1.5 * goal)

    # Timing.
    prior_single = [solve_folds(previous, [i], [locks]) for i, locks in items]
    t_cold = per_reading(lambda item: singular_reading(current, *item), items[:30], args.repeats)
    t_cold_batch = median_time(lambda: solve_folds(current, released, q_locked),
                               max(1, args.repeats // 2)) / len(items)
    t_warm = statistics.median(
        median_time(lambda: solve_folds(current, [i], [locks], warm=prior_single[n]),
                    args.repeats) for n, (i, locks) in enumerate(items))
    t_warm_batch_total = median_time(
        lambda: solve_folds(current, released, q_locked, warm=prior), args.repeats * 4)
    t_warm_batch = t_warm_batch_total / len(items)
    t_bisection = per_reading(
        lambda item: singular_reading_bisection(current, *item, tol=tol), few, 1)
    q_fds = np.random.default_rng(2).uniform(*BAND, (1000, 3))
    q_fds = q_fds[np.ptp(q_fds, axis=1) < 0.05]     # well inside the workspace
    t_fds = per_reading(lambda q: forward_kinematics(current, q), q_fds[:100], args.repeats)
    t_fds_batch = median_time(lambda: forward_kinematics(current, q_fds),
                              args.repeats) / len(q_fds)

    ms = 1e3
    print(f'singular readings, nominal robot +-{PERTURBATION:g} (m, rad), {len(items)} releases '
          f'with unequal locks; median of {args.repeats} runs')
    print(f'{"method":<38}{"per reading":>14}{"max error":>14}')
    rows = [
        ('fold, cold (tracing), single', t_cold, fold_error),
        (f'fold, cold (tracing), batch of {len(items)}', t_cold_batch, None),
        ('fold, warm, single', t_warm, fold_error),
        (f'fold, warm, batch of {len(items)} + derivatives', t_warm_batch, None),
        (f'bisection, tol {tol:g} m ({len(few)} readings)', t_bisection, bisection_error),
        ('FDS, single', t_fds, None),
        (f'FDS, batch of {len(q_fds)}', t_fds_batch, None),
    ]
    for label, seconds, error in rows:
        error_text = f'{error:.1e} m' if error is not None else ''
        print(f'{label:<38}{seconds * ms:>11.4f} ms{error_text:>14}')
    print('bisection accuracy by tol (m): '
          + ', '.join(f'{t:g}: {e:.1e}' for t, e in sweep))
    if bisection_error > 1.5 * fold_error:
        print(f'the bisection cannot reach the fold accuracy ({fold_error:.1e} m); it is timed '
              f'at its best ({bisection_error:.1e} m), which favours it')
    ratios = [
        ('warm single vs bisection', t_bisection / t_warm, '>= 30x'),
        ('warm batched vs bisection', t_bisection / t_warm_batch, '>= 30x'),
        ('cold single vs bisection', t_bisection / t_cold, '>= 1x'),
        ('cold batched vs bisection', t_bisection / t_cold_batch, '>= 1x'),
    ]
    for label, ratio, target in ratios:
        print(f'{label:<38}{ratio:>11.1f} x   (target {target})')
    print(f'{"warm batch of 100 with derivatives":<38}{t_warm_batch_total * ms:>11.2f} ms  '
          f'(target < 50 ms)')


if __name__ == '__main__':
    main()
