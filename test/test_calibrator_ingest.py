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
Test the calibrator node's ingest and its answers, in its own process, fed by this test.

Bursts of readings stored whole with gaps and rejections counted, a kill -9 during a burst
leaving a prefix of complete lines, readings left out by request, references given with the
request, the figures of a failed call, the latched idle progress, and resuming after a restart.
Readings are the model's singular readings of the simulated robot for the default plan.
"""

import json
import math
import os
import signal

import numpy as np
from prs3_calibration.service.dataset import ReadingDataset
from ros_harness import spin_until
from synthetic_readings import stored_readings, true_robot
from test_calibrator_node import Calibrator, messages, NOISE_STD, TIMEOUT_SEC, vector

__all__ = ['messages']   # the fixture, used by name

SKIPPED_NUMBERS = (100, 2001, 2002, 2003)


def test_a_burst_is_stored_whole_with_gaps_and_rejections_counted(
        ros_processes, ros_node, messages, tmp_path):
    node = Calibrator(ros_processes, ros_node, messages, tmp_path).start()
    readings = stored_readings(repeat=63)                       # 3024 readings at once
    numbers = [n for n in range(1, len(readings) + len(SKIPPED_NUMBERS) + 1)
               if n not in SKIPPED_NUMBERS]
    node.publish(readings, sequences=numbers, peak_std=2e-7)
    node.publish_raw(0, [0.3, 0.25, 0.26], peak_std=-1e-9)       # negative standard error
    node.publish_raw(0, [0.3, 0.25, 0.27], peak_std=math.inf)    # infinite one
    assert node.wait_for_readings(len(readings), timeout_sec=90.0), node.process.output()
    lines = [json.loads(line) for line in node.dataset.read_text().splitlines()]
    assert len(lines) == len(readings)
    assert all(line['std'] == 2e-7 for line in lines)
    assert ros_processes.stop(node.process) == 0
    log = node.process.output()
    assert '1 reading(s) missing (numbers 100)' in log
    assert '3 reading(s) missing (numbers 2001-2003)' in log
    assert 'peak_std must be finite and >= 0 m' in log
    assert (f'readings received: {len(readings) + 2}, stored: {len(readings)} (dataset now '
            f'{len(readings)}), rejected: 2 (peak_std: 2)') in log
    assert 'missing (gaps in the reading numbers): 4' in log


def test_kill_9_during_a_burst_keeps_a_prefix_of_complete_lines(ros_processes, ros_node,
                                                                messages, tmp_path):
    node = Calibrator(ros_processes, ros_node, messages, tmp_path).start()
    readings = stored_readings(repeat=63)
    node.publish(readings)
    assert spin_until(ros_node, lambda: any(p.readings >= 300 for p in node.progress), 60.0)
    os.kill(node.process.pid, signal.SIGKILL)
    node.process.wait(TIMEOUT_SEC)
    acknowledged = max(p.readings for p in node.progress)
    data = node.dataset.read_bytes()
    complete = data[:data.rfind(b'\n') + 1]
    # Only a write never acknowledged may be cut short; every complete line is a reading.
    stored = ReadingDataset(node.dataset, repair=False)
    assert len(stored) == len(complete.splitlines())
    assert stored.readings == readings[:len(stored)]
    assert len(stored) >= acknowledged >= 300


def test_requests_exclude_readings_carry_references_and_fail_with_the_kept_figures(
        ros_processes, ros_node, messages, tmp_path):
    msg, _, _ = messages
    node = Calibrator(ros_processes, ros_node, messages, tmp_path, progress_rate_hz=4.0)
    node.start()

    # Idle: repeated at the configured rate, and latched for a late subscriber.
    node.progress.clear()
    spin_until(ros_node, lambda: False, 1.6)
    assert len(node.progress) >= 4
    assert all(p.state == msg.CalibrationProgress.IDLE and math.isnan(p.rms_residual)
               for p in node.progress)
    from rclpy.qos import DurabilityPolicy
    (info,) = ros_node.get_publishers_info_by_topic('calibration/progress')
    assert info.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL

    # No calibration yet: a failure says its figures are NaN, and they are.
    response = node.calibrate()
    assert not response.success and 'NaN' in response.message
    assert math.isnan(response.rms_residual) and math.isnan(response.condition_number)
    assert np.all(np.isnan(vector(response.std_dev)))
    assert response.absolute_reference == 'none' and response.reference_note

    # Reading 49 is one the model cannot produce: the robust fit sets it aside, named.
    readings = stored_readings(noise_std=NOISE_STD, seed=9)
    node.publish(readings)
    node.publish_raw(0, [0.0, 0.0, 0.0])
    assert node.wait_for_readings(len(readings) + 1)
    response = node.calibrate()
    assert response.success, response.message
    assert 'set aside' in response.message and '49' in response.message, response.message

    d01 = float(true_robot().d0[0])
    node.progress.clear()
    good = node.calibrate(exclude_readings=[49],
                          references=f'{{priors: {{d01: {{value: {d01!r}, std: 1.0e-7}}}}}}')
    assert good.success, good.message
    assert good.readings_used == len(readings)
    assert good.absolute_reference == 'prior' and 'prior' in good.reference_note
    assert len(node.dataset.read_text().splitlines()) == len(readings) + 1   # still stored
    running = [p for p in node.progress if p.state == msg.CalibrationProgress.RUNNING]
    assert running[0].iteration == 0 and math.isnan(running[0].cost)
    assert math.isnan(running[0].rms_residual)
    assert all(math.isfinite(p.cost) for p in running[1:])

    def assert_kept_figures(response):
        assert not response.success
        assert np.array_equal(vector(response.parameters), vector(good.parameters))
        assert np.array_equal(vector(response.std_dev), vector(good.std_dev))
        assert response.rms_residual == good.rms_residual
        assert response.condition_number == good.condition_number
        assert response.readings_used == good.readings_used
        assert response.absolute_reference == 'prior'

    both = node.calibrate(reference_file=str(tmp_path / 'r.yaml'), references='{}')
    assert 'at most one' in both.message
    assert_kept_figures(both)
    bad = node.calibrate(references='{priors: {d09: {value: 1.0, std: 1.0}}}')
    assert 'request references: inline YAML: priors.d09' in bad.message
    assert_kept_figures(bad)
    missing = node.calibrate(exclude_readings=[50])
    assert 'reading number 50 does not exist (accepted: 1 to 49' in missing.message
    assert_kept_figures(missing)

    # A restart resumes from the calibrated file, and answers with its figures.
    assert ros_processes.stop(node.process) == 0
    node.start()
    assert 'resuming from ' + str(node.output) in node.process.output()
    assert_kept_figures(node.calibrate(exclude_readings=[0]))
    assert ros_processes.stop(node.process) == 0

    # Unless resume is false.
    node.parameters['resume'] = 'false'
    node.start()
    assert 'resume is false' in node.process.output()
    assert math.isnan(node.calibrate(exclude_readings=[0]).rms_residual)
