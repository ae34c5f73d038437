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
A plan run for the simulation: commanded moves and releases strung into one encoder stream.

Between releases :func:`commanded_move` drives all joints to the next release start
(kinematic, minimum-jerk: the drives hold the loop closed); :func:`simulate_plan` yields the
moves, holds and releases (:func:`~prs3_calibration.simulation.simulator.simulate_release`)
of a plan in order, at the encoder rate, reproducibly seeded.
"""

from dataclasses import dataclass, fields
import math

import numpy as np
from prs3_calibration.core.kinematics import KinematicsError
from prs3_calibration.core.model_lookup import model_named
from prs3_calibration.core.readings import full_readings
from prs3_calibration.simulation.simulator import (
    checked_encoder, checked_rate, encoder_readings, ReleasePhysics, simulate_release)


@dataclass(frozen=True)
class MoveResult:
    """A commanded move sampled at the encoder rate: `t` (N,) s, `q_true` (N, 3) m, `velocity`."""

    t: np.ndarray
    q_true: np.ndarray
    velocity: np.ndarray


def commanded_move(q_from, q_to, rate_hz=1000.0, speed=0.2, min_duration=0.1):
    """
    Return the samples of a commanded move of all joints from `q_from` to `q_to` (m).

    Minimum-jerk profile q(u) = q_from + (q_to - q_from)(10 u^3 - 15 u^4 + 6 u^5), u = t / T,
    with T long enough that no joint exceeds `speed` (m/s; peak 1.875 |dq| / T) and at least
    `min_duration` (s). Samples at k / rate_hz from 0 up to the first one at or after T; the
    move is kinematic (the drives hold the loop closed), not integrated under gravity.
    """
    rate_hz = checked_rate(rate_hz)
    q_from, q_to = (np.asarray(v, dtype=float).reshape(3) for v in (q_from, q_to))
    if not (np.all(np.isfinite(q_from)) and np.all(np.isfinite(q_to))):
        raise ValueError('commanded_move: readings must be finite (m)')
    for name, value in (('speed', speed), ('min_duration', min_duration)):
        if not (math.isfinite(value) and value > 0.0):
            raise ValueError(f'commanded_move: {name} must be a finite number > 0, got {value!r}')
    delta = q_to - q_from
    duration = max(float(min_duration), 1.875 * float(np.max(np.abs(delta))) / speed)
    t = np.arange(int(math.ceil(duration * rate_hz - 1e-9)) + 1) / rate_hz
    u = np.clip(t / duration, 0.0, 1.0)[:, None]
    shape = u ** 3 * (10.0 - 15.0 * u + 6.0 * u ** 2)
    rate = 30.0 * u ** 2 * (1.0 - u) ** 2 / duration
    return MoveResult(t, q_from + shape * delta, rate * delta)


@dataclass(frozen=True)
class Segment:
    """
    A piece of a plan run: a commanded move, a hold or a release, at the encoder rate.

    `kind` 'move', 'hold' or 'release'; `index` the release's position in the plan (a move
    or a hold leads to release `index`); `q` (N, 3) reported readings (m), `velocity` (N, 3)
    m/s, samples at k / rate_hz from the segment start; `release` the ReleaseResult (releases
    only), `error` the reason a release could not be simulated (then `q` is empty and the
    robot stays put).
    """

    kind: str
    index: int
    q: np.ndarray
    velocity: np.ndarray
    released: int
    q_locked: np.ndarray
    release: object = None
    error: str = ''


def _simulate_release_of_vector(model_name, vector, *arguments, **keywords):
    """Run simulate_release for the robot of a model's parameter vector (worker processes)."""
    return simulate_release(model_named(model_name).parameters(vector), *arguments, **keywords)


def simulate_plan(robot, plan, *, rate_hz=1000.0, encoder_resolution=0.0,
                  encoder_noise_std=0.0, seed=None, move_speed=0.2, initial=None,
                  executor=None, lookahead=2, wait_hold=None, **physics):
    """
    Yield the Segments of a plan run, in order.

    `plan` a prs3_calibration.core.plan.Plan (or a sequence of (released, locked pair)); before
    each release a commanded move (peak speed `move_speed`, m/s) goes from the current pose to
    the release start (the mean of the locked readings); `initial` the readings (3,) the robot
    starts at (default: the first release start). `seed` an int, None or a numpy SeedSequence:
    each release and the moves draw their noise from children of it, so a run is reproducible
    whichever way it is computed. `executor` a concurrent.futures Executor to simulate up to
    `lookahead` releases ahead in other processes (default: each when reached, here);
    `wait_hold` (s) if given: while the next release is not ready, yield 'hold' segments of
    that length at the start pose instead of blocking (the robot waits for its controller);
    0 yields empty 'hold' segments, for a caller that waits in its own way.
    Other options as in :func:`simulate_release`.
    """
    releases = list(plan)
    physics_options = ReleasePhysics.from_options(physics)
    rate_hz = checked_rate(rate_hz)
    checked_encoder(encoder_resolution, encoder_noise_std)
    sequence = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
    move_seed, *release_seeds = sequence.spawn(len(releases) + 1)
    move_rng = np.random.default_rng(move_seed)
    options = {f.name: getattr(physics_options, f.name) for f in fields(ReleasePhysics)}

    def job(index):
        released, q_locked = releases[index]
        arguments = (robot, released, q_locked)
        keywords = dict(options, rate_hz=rate_hz, encoder_resolution=encoder_resolution,
                        encoder_noise_std=encoder_noise_std, seed=release_seeds[index])
        if executor is None:
            return arguments, keywords
        # Parameter objects do not pickle: send the model's name and vector to the other process.
        return executor.submit(_simulate_release_of_vector, robot.model.name, robot.as_vector(),
                               *arguments[1:], **keywords)

    ahead = {}
    pose = None if initial is None else np.asarray(initial, dtype=float).reshape(3)
    for index, (released, q_locked) in enumerate(releases):
        if executor is not None:
            for later in range(index, min(index + 1 + lookahead, len(releases))):
                if later not in ahead:
                    ahead[later] = job(later)
        q_locked = np.asarray(q_locked, dtype=float)
        target = full_readings(released, q_locked[None, :], np.mean(q_locked))[0]
        pose = target if pose is None else pose
        if np.max(np.abs(target - pose)) > 0.0:
            move = commanded_move(pose, target, rate_hz, move_speed)
            yield Segment('move', index, encoder_readings(
                move.q_true, encoder_resolution, encoder_noise_std, move_rng), move.velocity,
                released, q_locked)
            pose = target
        if executor is not None and wait_hold is not None:
            count = int(round(wait_hold * rate_hz)) if wait_hold > 0.0 else 0
            while not ahead[index].done():
                q = encoder_readings(np.tile(pose, (count, 1)), encoder_resolution,
                                     encoder_noise_std, move_rng)
                yield Segment('hold', index, q, np.zeros_like(q), released, q_locked)
        try:
            if executor is None:
                arguments, keywords = job(index)
                result = simulate_release(*arguments, **keywords)
            else:
                result = ahead.pop(index).result()
        except (KinematicsError, ValueError) as error:
            yield Segment('release', index, np.zeros((0, 3)), np.zeros((0, 3)), released,
                          q_locked, error=str(error))
            continue
        pose = result.q_true[-1].copy()
        yield Segment('release', index, result.q, result.velocity, released, q_locked,
                      release=result)
