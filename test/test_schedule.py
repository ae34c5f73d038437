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

"""Test the driver's sample schedule: exact stamps, pacing, and events at their samples."""

import numpy as np
from prs3_calibration.simulation.schedule import Block, samples_per_second, SampleSchedule
import pytest


def block(count, start=0.0, events=()):
    """Return a Block of `count` samples numbered from `start` in every column."""
    q = start + np.arange(count, dtype=float)[:, None] * np.ones(3)
    return Block(q, -q, events)


def drain(schedule, budget, refill=lambda: None):
    """Return the items take() yields, as ('event', e) or ('samples', first values, first)."""
    out = []
    for item in schedule.take(budget, refill):
        if item[0] == 'event':
            out.append(item)
        else:
            _, q, velocity, first = item
            np.testing.assert_array_equal(velocity, -q)
            out.append(('samples', q[:, 0].tolist(), first))
    return out


def test_stamps_are_exact_integer_nanoseconds_from_the_epoch():
    schedule = SampleSchedule(3000.0, 1_700_000_000_123_456_789)
    assert schedule.stamp_ns(0) == 1_700_000_000_123_456_789
    # 1 / 3000 s is not a whole number of ns: each stamp is rounded on its own, no drift.
    assert schedule.stamp_ns(3) == 1_700_000_000_124_456_789
    assert schedule.stamp_ns(3_000_000) == 1_700_001_000_123_456_789
    assert schedule.seconds(3000) == pytest.approx(1_700_000_001.123456789, abs=1e-6)


def test_events_come_before_their_sample_and_runs_stop_at_the_budget():
    schedule = SampleSchedule(1000.0, 0)
    schedule.append(block(5, events=[(0, 'start'), (2, 'middle'), (5, 'end')]))
    schedule.append(Block.event_only('alone'))
    schedule.append(block(3, start=100.0))
    assert schedule.queued_end() == 8
    items = drain(schedule, 4)
    assert items == [('event', 'start'), ('samples', [0.0, 1.0], 0), ('event', 'middle'),
                     ('samples', [2.0, 3.0], 2)]
    assert schedule.sample_count == 4 and not schedule.starved
    items = drain(schedule, 10)
    assert items == [('samples', [4.0], 4), ('event', 'end'), ('event', 'alone'),
                     ('samples', [100.0, 101.0, 102.0], 5)]
    assert schedule.starved and schedule.sample_count == 8 == schedule.queued_end()


def test_an_empty_queue_is_refilled_and_a_refill_with_nothing_starves():
    schedule = SampleSchedule(1000.0, 0)
    refills = []

    def refill():
        refills.append(len(refills))
        if len(refills) == 1:
            schedule.append(block(2))
    assert drain(schedule, 5, refill) == [('samples', [0.0, 1.0], 0)]
    assert refills == [0, 1] and schedule.starved


def test_the_sample_count_already_counts_a_run_when_it_is_yielded():
    schedule = SampleSchedule(1000.0, 0)
    schedule.append(block(3, events=[(3, 'after')]))
    seen = []
    for item in schedule.take(10, lambda: None):
        seen.append((item[0], schedule.sample_count))
    assert seen == [('samples', 3), ('event', 3)]


def test_samples_given_back_are_handed_out_again_with_the_same_numbers_and_events():
    # A publish refused midway (a full writer history): the run's unpublished tail goes back.
    schedule = SampleSchedule(1000.0, 0)
    schedule.append(block(4, events=[(4, 'end')]))
    schedule.append(block(2, start=100.0))
    taken = schedule.take(10, lambda: None)
    assert next(taken)[3] == 0 and schedule.sample_count == 4
    schedule.give_back(3)               # sample 0 was published, 1-3 were not
    assert schedule.sample_count == 1 == schedule.queued_end() - 5
    assert drain(schedule, 10) == [('samples', [1.0, 2.0, 3.0], 1), ('event', 'end'),
                                   ('samples', [100.0, 101.0], 4)]
    with pytest.raises(ValueError, match='cannot give back 1 samples'):
        schedule.give_back(1)           # nothing pending: no run to give back


def test_pacing_hands_out_samples_at_the_rate_and_says_how_long_to_wait():
    schedule = SampleSchedule(1000.0, 0)
    schedule.set_pacing(500.0, now=10.0)
    assert schedule.due(10.0) == (1, 0.0)          # one due at once (from rest)
    assert schedule.due(10.25) == (125, 0.0)
    schedule.append(block(60))
    drain(schedule, 50)
    due, wait = schedule.due(10.05)
    assert due == 0 and wait == pytest.approx(0.05)
    # A new pacing counts from the samples handed out so far.
    schedule.set_pacing(2000.0, now=20.0)
    assert schedule.due(20.5) == (1000, 0.0)


def test_samples_per_second_is_capped_and_zero_means_as_fast_as_allowed():
    assert samples_per_second(2.0, 1000.0, 3000.0) == 2000.0
    assert samples_per_second(5.0, 1000.0, 3000.0) == 3000.0
    assert samples_per_second(0.0, 1000.0, 3000.0) == 3000.0


@pytest.mark.parametrize('rate', [0.0, -1.0, float('nan'), float('inf')])
def test_a_bad_rate_is_refused(rate):
    with pytest.raises(ValueError, match='rate_hz must be a finite number > 0'):
        SampleSchedule(rate, 0)
