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
Calibrator node: collects singular readings, identifies the parameters on request.

Subscribes to ``singular_readings``; every valid reading is appended (fsync'd) to the JSON
Lines dataset ``dataset_file`` and the dataset is reloaded on start, so a restart loses and
duplicates nothing (:mod:`prs3_calibration.service.dataset`). The ``calibrate`` service
(prs3_calibration_msgs/Calibrate) runs :func:`prs3_calibration.service.solve.solve` in an executor
worker thread from the current parameters (the nominal file at start, then the last
successful calibration), publishing ``calibration/progress`` every LM iteration; on success
it publishes ``calibration/parameters`` (transient local) and writes ``output_file``. A
request while one runs is refused at once. ``clear_readings`` (std_srvs/Trigger) archives the
dataset and starts a new one. Bad readings and bad requests are answered and logged; the node
never dies on input. Names are relative, so namespaces and remapping apply.
"""

import os
from pathlib import Path
import sys
import threading
import traceback

from prs3_calibration.core.calibration import CalibrationError
from prs3_calibration.core.model import KinematicParameters
from prs3_calibration.ros.interface import (
    CALIBRATE_SERVICE, CLEAR_READINGS_SERVICE, parameters_message, PARAMETERS_QOS,
    PARAMETERS_TOPIC, PROGRESS_QOS, PROGRESS_TOPIC, READINGS_QOS, READINGS_TOPIC)
from prs3_calibration.ros.parameters import (
    accept_run_time_changes, declare_parameters, integer, names, number, numbers, one_of,
    ParameterError, ParameterSpec, text)
from prs3_calibration.ros.runner import run_node
from prs3_calibration.service.dataset import (
    checked_reading, DatasetError, DEFAULT_POSITION_LIMITS, ReadingDataset)
from prs3_calibration.service.paths import config_file
from prs3_calibration.service.solve import (
    checked_fixed, DEFAULT_MAX_ITERATIONS, solve, solve_settings, write_calibrated_yaml)
from prs3_calibration_msgs.msg import CalibrationProgress, SingularReading
from prs3_calibration_msgs.msg import KinematicParameters as KinematicParametersMsg
from prs3_calibration_msgs.srv import Calibrate
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.executors import MultiThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_srvs.srv import Trigger

#: Accepted values of the `model` parameter.
MODEL_NAMES = ('12', 'extended', 'auto')
RUNNING_REFUSAL = ('a calibration is running: parameter change refused; set it again when the '
                   'calibration has finished (watch calibration/progress)')
BUSY_MESSAGE = ('a calibration is already running: request refused; call again when it has '
                'finished (watch calibration/progress)')


class _Cancelled(Exception):
    """The node is shutting down: abandon the running calibration."""


def ros_home():
    """Return the ROS home directory ($ROS_HOME, default ~/.ros)."""
    return Path(os.environ.get('ROS_HOME') or Path.home() / '.ros')


def default_nominal_file():
    """Return the installed nominal_robot.yaml, or '' when the package is not installed."""
    try:
        return str(config_file('nominal_robot.yaml'))
    except FileNotFoundError:
        return ''


def _home_file(name):
    """Return a default computed at start-up: `name` under $ROS_HOME/prs3_calibration."""
    return lambda: str(ros_home() / 'prs3_calibration' / name)


def _nominal_file(name, value):
    if not isinstance(value, str):
        raise ParameterError(f'{name} must be a file path (string), got {value!r}')
    if not value:
        raise ParameterError(f'{name} is empty and no installed nominal_robot.yaml was found: '
                             'set it to a parameter YAML file')
    return value


def _position_limits(name, value):
    limits = numbers(2)(name, value) if isinstance(value, (list, tuple)) else None
    if limits is None or not limits[0] < limits[1]:
        raise ParameterError(f'{name} must be [low, high] metres with low < high, got '
                             f'{value!r}')
    return limits


def _fixed_names(name, value):
    value = names(what='parameter names')(name, value)
    try:
        return list(checked_fixed(value, name))
    except ValueError as error:
        raise ParameterError(str(error)) from None


PARAMETERS = (
    ParameterSpec('nominal_file', default_nominal_file, 'Initial (nominal) parameters, YAML '
                  'loadable by KinematicParameters.from_yaml (default: the installed '
                  'config/nominal_robot.yaml).', _nominal_file),
    ParameterSpec('dataset_file', _home_file('readings.jsonl'), 'JSON Lines file of accepted '
                  'readings (appended, fsynced, reloaded on start; default: '
                  '$ROS_HOME/prs3_calibration/readings.jsonl).',
                  text(nonempty=True, what='a file path')),
    ParameterSpec('output_file', _home_file('calibrated_robot.yaml'), 'Calibrated parameters '
                  'YAML written after each successful calibration (empty: none; default: '
                  '$ROS_HOME/prs3_calibration/calibrated_robot.yaml).',
                  text(what='a file path (empty: none)')),
    ParameterSpec('position_limits', list(DEFAULT_POSITION_LIMITS), 'Plausible range '
                  '[low, high] of every encoder reading, metres; readings outside are '
                  'rejected.', _position_limits),
    # Tuned between calibrations: settable with `ros2 param set`, refused while one runs.
    ParameterSpec('noise_std', 0.0, 'Encoder noise standard deviation, metres (>= 0; 0: '
                  'unknown, covariance scaled by the fit).', number(0.0, unit='m (0: unknown)'),
                  runtime=True),
    ParameterSpec('min_readings', 12, 'Fewest readings a calibration runs on (integer >= 1).',
                  integer(1), runtime=True),
    ParameterSpec('max_iterations', DEFAULT_MAX_ITERATIONS, 'LM iterations allowed per '
                  'calibration (integer >= 1).', integer(1), runtime=True),
    ParameterSpec('fixed_parameters', [], 'Parameters held at their current values when a '
                  'request names none (any of alpha beta r_p l1 l2 l3 gamma1 gamma2 gamma3 d01 '
                  'd02 d03).', _fixed_names, runtime=True,
                  static_type=Parameter.Type.STRING_ARRAY),
    ParameterSpec('reference_file', '', 'YAML of absolute references (priors: d01 homing; '
                  'heights: platform heights); empty: none.',
                  text(what='a file path (empty: none)'), runtime=True),
    ParameterSpec('model', '12', "Kinematic model fitted: '12' (the 12-parameter model), "
                  "'extended' or 'auto'.", one_of(*MODEL_NAMES), runtime=True),
)


def reading_cost(count, rms):
    """
    Return the cost 0.5 sum(r^2) (m^2) of `count` reading residuals of RMS `rms` (m).

    What CalibrationProgress.cost reports: the solver's own cost is weighted (dimensionless)
    and includes priors and references.
    """
    return 0.5 * count * rms * rms


class CalibratorNode(Node):
    """Collect readings, serve calibrate and clear_readings (see the module docstring)."""

    def __init__(self, **kwargs):
        super().__init__('calibrator', **kwargs)
        self._read_parameters()
        self.current = self._load_nominal()
        self.current_source = self.nominal_file
        try:
            self.dataset = ReadingDataset(self.dataset_file, self.position_limits)
        except DatasetError as error:
            raise ParameterError(f'dataset_file: {error}') from None
        for note in self.dataset.load_notes:
            self.get_logger().warning(note)
        self.rejected = 0
        self.duplicates = 0
        self.calibrations = 0
        self.state = (CalibrationProgress.COLLECTING if len(self.dataset)
                      else CalibrationProgress.IDLE)
        self.stopping = threading.Event()
        self._data_lock = threading.Lock()
        self._solve_lock = threading.Lock()
        self._running_readings = 0
        # Readings and clear_readings are serialised; calibrate is reentrant so that a second
        # request is answered (refused) while the first runs in another executor thread.
        collect_group = MutuallyExclusiveCallbackGroup()
        self._progress_pub = self.create_publisher(
            CalibrationProgress, PROGRESS_TOPIC, PROGRESS_QOS)
        self._parameters_pub = self.create_publisher(
            KinematicParametersMsg, PARAMETERS_TOPIC, PARAMETERS_QOS)
        self._readings_sub = self.create_subscription(
            SingularReading, READINGS_TOPIC, self._on_reading, READINGS_QOS,
            callback_group=collect_group)
        self._calibrate_service = self.create_service(
            Calibrate, CALIBRATE_SERVICE, self._on_calibrate,
            callback_group=ReentrantCallbackGroup())
        self._clear_service = self.create_service(
            Trigger, CLEAR_READINGS_SERVICE, self._on_clear, callback_group=collect_group)
        accept_run_time_changes(self, PARAMETERS, self._on_set_parameters)
        self.get_logger().info(
            f'collecting singular readings on {self._readings_sub.topic_name} into '
            f'{self.dataset_file} ({len(self.dataset)} loaded); initial parameters from '
            f'{self.nominal_file}; {self.settings.describe()}; at least {self.min_readings} '
            f'readings per calibration; results to {self.output_file or "(no file)"}')
        self.publish_progress()

    # -- parameters -------------------------------------------------------------------------

    def _read_parameters(self):
        values = declare_parameters(self, PARAMETERS)
        self.nominal_file = values['nominal_file']
        self.dataset_file = values['dataset_file']
        self.output_file = values['output_file']
        self.position_limits = tuple(values['position_limits'])
        self._tunable = {spec.name: values[spec.name] for spec in PARAMETERS if spec.runtime}
        self._apply_tunable(self._tunable)
        for name, path in (('dataset_file', self.dataset_file),
                           ('output_file', self.output_file)):
            if path:
                self._check_writable(name, Path(path))

    def _apply_tunable(self, values):
        """Check the run-time parameters together and make them current (or raise)."""
        try:
            fixed = checked_fixed(values['fixed_parameters'], 'fixed_parameters')
        except ValueError as error:
            raise ParameterError(str(error)) from None
        try:
            settings = solve_settings(fixed, values['reference_file'], values['noise_std'],
                                      values['max_iterations'])
        except ValueError as error:
            raise ParameterError(f'reference_file: {error}') from None
        self.settings = settings
        self.min_readings = values['min_readings']
        self.model = values['model']
        self._tunable = dict(values)

    def _on_set_parameters(self, changes):
        """Apply `ros2 param set` changes of run-time parameters (checked by their specs)."""
        # Holding the solve lock: a calibration cannot start half-way through the change.
        if not self._solve_lock.acquire(blocking=False):
            raise ParameterError(RUNNING_REFUSAL)
        try:
            self._apply_tunable({**self._tunable, **changes})
        finally:
            self._solve_lock.release()
        self.get_logger().info(
            'parameters set: ' + ', '.join(f'{name} = {value!r}' for name, value
                                           in changes.items())
            + f'; now {self.settings.describe()}; at least {self.min_readings} readings; '
            f'model {self.model}')

    @staticmethod
    def _check_writable(name, path):
        folder = path.parent
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            raise ParameterError(f'{name}: cannot create folder {folder}: {error.strerror}')
        if path.is_dir() or not os.access(folder, os.W_OK):
            raise ParameterError(f'{name}: {path} is not a writable file path')

    def _load_nominal(self):
        try:
            return KinematicParameters.from_yaml(self.nominal_file)
        except ValueError as error:
            raise ParameterError(f'nominal_file: {error}') from None

    # -- progress ---------------------------------------------------------------------------

    def publish_progress(self, state=None, iteration=0, cost=0.0, rms=0.0, message='',
                         readings=None):
        """Publish a CalibrationProgress (metres; state one of its constants)."""
        if state is not None:
            self.state = state
        msg = CalibrationProgress()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.state = self.state
        msg.readings = len(self.dataset) if readings is None else readings
        msg.iteration = int(iteration)
        msg.cost = float(cost)
        msg.rms_residual = float(rms)
        msg.message = message
        try:
            self._progress_pub.publish(msg)
        except Exception:   # the context is shutting down: nobody to tell
            if not self.stopping.is_set():
                raise

    # -- readings ---------------------------------------------------------------------------

    def _on_reading(self, msg):
        stamp = msg.header.stamp
        try:
            reading = checked_reading(msg.released_joint, msg.position,
                                      (stamp.sec, stamp.nanosec), msg.fit_rms,
                                      msg.samples_used, self.position_limits)
        except ValueError as error:
            self.rejected += 1
            self.get_logger().warning(
                f'rejected singular reading (not stored): {error}; rejected so far: '
                f'{self.rejected}')
            return
        with self._data_lock:
            try:
                added = self.dataset.add(reading)
            except OSError as error:
                self.rejected += 1
                self.get_logger().error(
                    f'cannot append to {self.dataset_file} ({error}): reading not stored')
                return
            count = len(self.dataset)
        if not added:
            self.duplicates += 1
            self.get_logger().info(
                f'duplicate singular reading ignored (stamp {stamp.sec}.{stamp.nanosec:09d}, '
                f'joint {reading.released}); duplicates so far: {self.duplicates}')
            return
        locked = [round(v, 9) for i, v in enumerate(reading.q) if i != reading.released]
        self.get_logger().info(
            f'reading {count} stored: joint {reading.released} peak '
            f'{reading.q[reading.released]:.9f} m, locked {locked} m')
        if not self._solve_lock.locked():
            self.publish_progress(CalibrationProgress.COLLECTING)

    def _on_clear(self, request, response):
        if self._solve_lock.locked():
            response.success = False
            response.message = 'a calibration is running: readings not cleared; try later'
            return response
        with self._data_lock:
            count = len(self.dataset)
            try:
                archived = self.dataset.archive()
            except OSError as error:
                response.success = False
                response.message = f'cannot archive {self.dataset_file}: {error}'
                return response
        response.success = True
        response.message = (f'archived {count} readings to {archived}; collecting into a new '
                            f'{self.dataset_file}' if archived else
                            f'no readings to archive; collecting into {self.dataset_file}')
        self.get_logger().info(response.message)
        self.publish_progress(CalibrationProgress.IDLE)
        return response

    # -- calibration ------------------------------------------------------------------------

    def _on_calibrate(self, request, response):
        if not self._solve_lock.acquire(blocking=False):
            self.get_logger().warning('calibrate request refused: one is already running')
            return self._answer(response, False, BUSY_MESSAGE)
        try:
            return self._calibrate(list(request.fixed_parameters), response)
        except Exception as error:   # a bug must not kill the node: answer and log it
            self.get_logger().error('calibration crashed:\n' + traceback.format_exc())
            return self._fail(response, f'internal error: {type(error).__name__}: {error}')
        finally:
            self._solve_lock.release()

    def _answer(self, response, success, message, result=None):
        response.success = success
        response.message = message
        if result is not None and success:
            response.parameters = parameters_message(result.parameters)
            response.std_dev = parameters_message(result.std_dev)
        else:
            response.parameters = parameters_message(self.current)
            response.std_dev = parameters_message([0.0] * 12)
        if result is not None:
            response.rms_residual = float(result.rms_residual)
            response.condition_number = float(result.condition_number)
            response.iterations = int(result.iterations)
            response.readings_used = int(result.readings_used)
        return response

    def _fail(self, response, message, result=None):
        message = f'calibration failed: {message}; previous parameters kept'
        self.get_logger().error(message)
        self.publish_progress(CalibrationProgress.FAILED, message=message,
                              rms=result.rms_residual if result else 0.0,
                              readings=self._running_readings or None)
        return self._answer(response, False, message, result)

    def _calibrate(self, fixed, response):
        try:
            settings = self.settings.with_fixed(fixed) if fixed else self.settings
        except ValueError as error:
            return self._fail(response, f'request fixed_parameters: {error}')
        with self._data_lock:
            readings = self.dataset.calibration_readings()
        self._running_readings = len(readings)
        if len(readings) < self.min_readings:
            return self._fail(response, f'{len(readings)} readings collected, at least '
                                        f'{self.min_readings} needed (parameter min_readings)')
        self.get_logger().info(f'calibrating {len(readings)} readings from '
                               f'{self.current_source}; {settings.describe()}')
        self.publish_progress(CalibrationProgress.RUNNING, readings=len(readings),
                              message=f'calibrating from {self.current_source}')
        try:
            result = solve(readings, self.current, settings, progress=self._on_iteration)
        except CalibrationError as error:
            return self._fail(response, str(error))
        except _Cancelled:
            return self._fail(response, 'cancelled: the node is shutting down')
        details = '; '.join([result.message] + result.warnings)
        if not result.success:
            return self._fail(response, details, result)
        if self.output_file:
            try:
                write_calibrated_yaml(self.output_file, result, settings, self.dataset_file,
                                      self.current_source)
            except OSError as error:
                return self._fail(response, f'converged, but output_file {self.output_file} '
                                            f'could not be written: {error}', result)
        self.current = result.parameters
        self.current_source = (f'the calibration of {self.output_file}' if self.output_file
                               else 'the previous calibration')
        self.calibrations += 1
        self._parameters_pub.publish(parameters_message(result.parameters))
        message = (f'calibrated from {result.readings_used} readings in {result.iterations} '
                   f'iterations: RMS residual {result.rms_residual * 1e6:.4g} um, condition '
                   f'number {result.condition_number:.4g}, absolute reference: '
                   f'{result.reference}; {details}'
                   + (f'; wrote {self.output_file}' if self.output_file else ''))
        self.get_logger().info(message)
        cost = reading_cost(result.readings_used, result.rms_residual)
        self.publish_progress(CalibrationProgress.SUCCEEDED, result.iterations, cost,
                              result.rms_residual, message, readings=result.readings_used)
        return self._answer(response, True, message, result)

    def _on_iteration(self, iteration, weighted_cost, rms):
        if self.stopping.is_set():
            raise _Cancelled()
        cost = reading_cost(self._running_readings, rms)
        self.publish_progress(CalibrationProgress.RUNNING, iteration, cost, rms,
                              readings=self._running_readings)

    def close(self):
        """Cancel a running calibration (at its next iteration): the node is stopping."""
        self.stopping.set()

    def summary(self):
        """Return a one-line account of the readings stored, rejected and calibrations run."""
        return (f'readings stored: {len(self.dataset)}, rejected: {self.rejected}, duplicates '
                f'ignored: {self.duplicates}, successful calibrations: {self.calibrations}')


def main(args=None):
    """Run the calibrator node until SIGINT or SIGTERM; return the exit status."""
    # Threads: one for a running calibration, others for readings, refusals and clear.
    return run_node('calibrator', CalibratorNode, lambda _: MultiThreadedExecutor(num_threads=4),
                    args)


if __name__ == '__main__':
    sys.exit(main())
