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
Benchmark the detector's reported peak precision against Monte Carlo.

For simulated releases of the nominal robot (several fold curvatures and dampings), many
encoder draws over each noiseless motion go through a fresh detector; the RMS of the reported
``peak_std`` is compared with the actual spread (standard deviation) of the fitted peak around
the true fold, at 0.1 um and 1 um encoder noise (0.1 um resolution). Target: the ratio
reported / actual within [0.7, 1.4].

Run from the repository root: ``python3 -m bench.detector_precision [--trials N] [--quick]``
(quick: 2 configurations, 60 trials, well under a minute).
"""

import argparse
import time

import numpy as np
from prs3_calibration.core.model import KinematicParameters
from prs3_calibration.detection.detector import SingularityDetector
from prs3_calibration.simulation.simulator import ReleaseOutcome, simulate_release

RATE_HZ = 1000.0
CONFIGURATIONS = [
    (0, (0.25, 0.25), {}),
    (1, (0.22, 0.30), {'damping': 30.0}),
    (2, (0.30, 0.27), {'damping': 100.0}),
    (0, (0.28, 0.24), {'damping': 0.0}),
    (1, (0.26, 0.29), {'damping': 3.0, 'platform_mass': 8.0}),
    (2, (0.23, 0.26), {'damping': 300.0, 'slider_mass': 0.2}),
]
NOISES = (1e-7, 1e-6)
RESOLUTION = 1e-7


def monte_carlo(result, noise_std, trials, seed):
    """Return (actual spread, RMS reported std, mean samples, lost) of `trials` draws (m)."""
    errors, reported, samples, lost = [], [], [], 0
    for trial in range(trials):
        noisy = result.with_encoder(RESOLUTION, noise_std, seed=seed + trial)
        detector = SingularityDetector()
        readings = []
        for stamp, positions in zip(noisy.t.tolist(), noisy.q.tolist()):
            readings.extend(detector.update(stamp, positions))
        if len(readings) != 1:
            lost += 1
            continue
        errors.append(readings[0].q[result.released] - result.true_peak)
        reported.append(readings[0].peak_std)
        samples.append(readings[0].samples)
    return (float(np.std(errors)), float(np.sqrt(np.mean(np.square(reported)))),
            float(np.mean(samples)), lost)


def main():
    """Print the reported / actual precision ratio per configuration and noise."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--trials', type=int, default=300, help='draws per case (300)')
    parser.add_argument('--quick', action='store_true', help='2 configurations, 60 trials')
    args = parser.parse_args()
    configurations = CONFIGURATIONS[:2] if args.quick else CONFIGURATIONS
    trials = 60 if args.quick else args.trials
    robot = KinematicParameters.nominal()
    print(f'{"joint":>5} {"locked (m)":>13} {"physics":>34} {"noise":>7} {"samples":>7} '
          f'{"actual um":>9} {"reported um":>11} {"ratio":>6} {"lost":>4}')
    ratios, start = [], time.perf_counter()
    for index, (released, locked, physics) in enumerate(configurations):
        result = simulate_release(robot, released, locked, rate_hz=RATE_HZ, **physics)
        if result.outcome is not ReleaseOutcome.PASSED_FOLD:
            print(f'configuration {index}: {result.reason}')
            continue
        for noise in NOISES:
            actual, reported, samples, lost = monte_carlo(result, noise, trials, 1000 * index)
            ratio = reported / actual
            ratios.append(ratio)
            print(f'{released:5d} {str(locked):>13} {str(physics or "default"):>34} '
                  f'{noise * 1e6:5.1f}um {samples:7.1f} {actual * 1e6:9.4f} '
                  f'{reported * 1e6:11.4f} {ratio:6.3f} {lost:4d}')
    inside = all(0.7 <= ratio <= 1.4 for ratio in ratios)
    print(f'ratio reported / actual: {min(ratios):.3f} to {max(ratios):.3f} over {len(ratios)} '
          f'cases of {trials} draws ({"all" if inside else "NOT all"} within [0.7, 1.4]); '
          f'{time.perf_counter() - start:.1f} s')


if __name__ == '__main__':
    main()
