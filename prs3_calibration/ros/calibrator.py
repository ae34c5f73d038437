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

Subscribes to ``singular_readings``; every valid reading is queued and appended to the JSON
Lines dataset ``dataset_file`` in group commits (many readings, one fsync; a reading counts
as stored only once it is on disk, :mod:`prs3_calibration.service.ingest`), and the dataset is
reloaded on start (damaged lines quarantined), so a restart loses and duplicates nothing
(:mod:`prs3_calibration.service.dataset`). Gaps in the detector's reading numbers are logged
and counted per publisher stream; a reading's ``peak_std`` is stored as ``std`` (0, the
message default of a detector that does not fill it, and NaN are stored as unknown). The
``calibrate`` service (prs3_calibration_msgs/Calibrate)
runs :func:`prs3_calibration.service.solve.solve` in an executor worker thread from the kept
parameters (the last successful calibration: after a restart the one in ``output_file`` when
``resume`` is true, else the nominal file), publishing ``calibration/progress`` every LM
iteration; on success it publishes ``calibration/parameters`` (a 12-parameter result) or
``calibration/extended_parameters`` (an extended one; both transient local) and writes
``output_file`` (either model; it reloads for ``resume``). The model fitted is the request's
``model``, or the node's ``model`` parameter when empty; ``auto`` fits the extended model only
when the 12-parameter one is inadequate and the readings identify it
(:mod:`prs3_calibration.service.model_choice`); on failure it keeps the previous result and
answers with its figures. A request while one runs is refused at once.
``calibration/progress`` is transient local and repeated while idle at ``progress_rate_hz``.
``clear_readings`` (std_srvs/Trigger) archives the dataset and starts a new one. Bad readings
and bad requests are answered and logged; the node never dies on input. Names are relative,
so namespaces and remapping apply.
"""

from collections import Counter
import math
import os
from pathlib import Path
import re
import sys
import threading
import time
import traceback

from prs3_calibration.core.calibration import CalibrationError
from prs3_calibration.core.extended_model import ExtendedParameters
from prs3_calibration.core.model import KinematicParameters
from prs3_calibration.ros.interface import (
    CALIBRATE_SERVICE, CLEAR_READINGS_SERVICE, extended_message, EXTENDED_PARAMETERS_QOS,
    EXTENDED_PARAMETERS_TOPIC, parameters_message, PARAMETERS_QOS, PARAMETERS_TOPIC,
    PROGRESS_PUBLISHER_QOS, PROGRESS_TOPIC, READINGS_QOS, READINGS_TOPIC)
from prs3_calibration.ros.parameters import (
    accept_run_time_changes, boolean, declare_parameters, integer, names, number, numbers,
    one_of, ParameterError, ParameterSpec, text)
from prs3_calibration.ros.runner import run_node
from prs3_calibration.service.calibrated import absolute_reference, KeptCalibration, resume_from
from prs3_calibration.service.dataset import (
    checked_reading, DatasetError, DEFAULT_POSITION_LIMITS, ReadingDataset)
from prs3_calibration.service.ingest import IngestQueue
from prs3_calibration.service.model_choice import MODEL_CHOICES, request_model, solve_model
from prs3_calibration.service.paths import config_file
from prs3_calibration.service.request import (
    exclusion_hint, request_settings, select_readings, unproducible_numbers)
from prs3_calibration.service.sequence import SequenceTracker
from prs3_calibration.service.solve import (
    checked_fixed, DEFAULT_MAX_ITERATIONS, solve, solve_settings, write_calibrated_yaml)
from prs3_calibration_msgs.msg import CalibrationProgress, SingularReading
from prs3_calibration_msgs.msg import ExtendedParameters as ExtendedParametersMsg
from prs3_calibration_msgs.msg import KinematicParameters as KinematicParametersMsg
from prs3_calibration_msgs.srv import Calibrate, Verify
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.executors import MultiThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_srvs.srv import Trigger

#: Accepted values of the `model` parameter.
MODEL_NAMES = MODEL_CHOICES
RUNNING_REFUSAL = ('a calibration is running: parameter change refused; set it again when the '
                   'calibration has finished (watch calibration/progress)')
NAN = float('nan')
#: Stored readings are logged one line per reading, or during a burst one line per second.
STORED_LOG_INTERVAL_SEC = 1.0
#: Readings one subscription dispatch takes at most, so that services are not starved.
MAX_READINGS_PER_DISPATCH = 1000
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
    ParameterSpec('resume', True, 'Start from output_file after a restart when it holds a '
                  'successful calibration (bool); false: from nominal_file.', boolean()),
    ParameterSpec('progress_rate_hz', 1.0, 'Rate at which the progress is repeated while no '
                  'calibration runs, Hz (> 0, at most 100).',
                  number(above=0.0, maximum=100.0, unit='Hz')),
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
                  'heights: platform heights; points: platform x, y, z); empty: none.',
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
        self.kept = self._initial_calibration()
        try:
            self.dataset = ReadingDataset(self.dataset_file, self.position_limits)
        except DatasetError as error:
            raise ParameterError(f'dataset_file: {error}') from None
        for note in self.dataset.load_notes:
            self.get_logger().warning(note)
        self.received = 0
        self.stored_now = 0
        self.rejected = Counter()      # reason (field name, or 'write failed') -> count
        self.duplicates = 0
        self.sequences = SequenceTracker()
        self.calibrations = 0
        self.state = (CalibrationProgress.COLLECTING if len(self.dataset)
                      else CalibrationProgress.IDLE)
        self.stopping = threading.Event()
        self._data_lock = threading.Lock()
        self._solve_lock = threading.Lock()
        self._progress_lock = threading.Lock()
        self._last_progress = None
        self._log_lock = threading.Lock()
        self._unlogged = None          # (first, last, writes) stored but not yet logged
        self._stored_logged_at = -math.inf
        self._running_readings = 0
        self.ingest = IngestQueue(self.dataset, self._on_stored, self._on_write_failed)
        # Readings and clear_readings are serialised; calibrate is reentrant so that a second
        # request is answered (refused) while the first runs in another executor thread.
        collect_group = MutuallyExclusiveCallbackGroup()
        self._progress_pub = self.create_publisher(
            CalibrationProgress, PROGRESS_TOPIC, PROGRESS_PUBLISHER_QOS)
        self._parameters_pub = self.create_publisher(
            KinematicParametersMsg, PARAMETERS_TOPIC, PARAMETERS_QOS)
        self._extended_pub = self.create_publisher(
            ExtendedParametersMsg, EXTENDED_PARAMETERS_TOPIC, EXTENDED_PARAMETERS_QOS)
        self._readings_sub = self.create_subscription(
            SingularReading, READINGS_TOPIC, self._on_reading, READINGS_QOS,
            callback_group=collect_group)
        self._calibrate_service = self.create_service(
            Calibrate, CALIBRATE_SERVICE, self._on_calibrate,
            callback_group=ReentrantCallbackGroup())
        self._clear_service = self.create_service(
            Trigger, CLEAR_READINGS_SERVICE, self._on_clear, callback_group=collect_group)
        self._verify_service = self.create_service(
            Verify, 'verify', self._on_verify, callback_group=ReentrantCallbackGroup())
        self._idle_timer = self.create_timer(1.0 / self.progress_rate_hz, self._on_idle_timer,
                                             callback_group=MutuallyExclusiveCallbackGroup())
        accept_run_time_changes(self, PARAMETERS, self._on_set_parameters)
        self.get_logger().info(
            f'collecting singular readings on {self._readings_sub.topic_name} into '
            f'{self.dataset_file} ({len(self.dataset)} loaded); initial parameters from '
            f'{self.kept.source}; {self.settings.describe()}; at least {self.min_readings} '
            f'readings per calibration; results to {self.output_file or "(no file)"}')
        self.publish_progress()

    @property
    def current(self):
        """Return the kept parameters (either model), the start of the next fit."""
        return self.kept.parameters

    def _initial_calibration(self):
        """Return the kept calibration to start from: the resumed output_file, or nominal."""
        nominal = KeptCalibration.nominal(self._load_nominal(), self.nominal_file)
        if not self.output_file or not Path(self.output_file).exists():
            return nominal
        if not self.resume:
            self.get_logger().info(f'resume is false: starting from the nominal parameters, '
                                   f'not from {self.output_file}')
            return nominal
        try:
            kept = resume_from(self.output_file)
        except ValueError as error:
            self.get_logger().warning(f'not resuming from output_file: {error}; starting from '
                                      f'the nominal parameters {self.nominal_file}')
            return nominal
        self.get_logger().info(
            f'resuming from {self.output_file}: a successful calibration of '
            f'{kept.readings_used} readings (RMS residual {kept.rms_residual * 1e6:.4g} um); '
            'parameter resume: false starts from the nominal parameters instead')
        return kept

    # -- parameters -------------------------------------------------------------------------

    def _read_parameters(self):
        values = declare_parameters(self, PARAMETERS)
        self.nominal_file = values['nominal_file']
        self.dataset_file = values['dataset_file']
        self.output_file = values['output_file']
        self.position_limits = tuple(values['position_limits'])
        self.resume = values['resume']
        self.progress_rate_hz = values['progress_rate_hz']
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

    def publish_progress(self, state=None, iteration=0, cost=NAN, rms=NAN, message='',
                         readings=None):
        """
        Publish a CalibrationProgress (metres; state one of its constants).

        `cost` and `rms` stay NaN when no evaluation stands behind the report.
        """
        with self._progress_lock:
            if state is not None:
                self.state = state
            msg = CalibrationProgress()
            msg.header.stamp = self.get_clock().now().to_msg()
            msg.state = self.state
            msg.readings = self.ingest.stored() if readings is None else readings
            msg.iteration = int(iteration)
            msg.cost = float(cost)
            msg.rms_residual = float(rms)
            msg.message = message
            self._last_progress = msg
            self._publish(msg)

    def _publish(self, msg):
        try:
            self._progress_pub.publish(msg)
        except Exception:   # the context is shutting down: nobody to tell
            if not self.stopping.is_set():
                raise

    def _on_idle_timer(self):
        """Repeat the latest report while idle (not solving), with a fresh stamp and count."""
        with self._log_lock:
            if self._unlogged is not None:
                self._log_stored()
        if self._solve_lock.locked():
            return
        with self._progress_lock:
            if self._solve_lock.locked() or self._last_progress is None:
                return
            msg = self._last_progress
            msg.header.stamp = self.get_clock().now().to_msg()
            if msg.state != CalibrationProgress.FAILED or not self._running_readings:
                msg.readings = self.ingest.stored()
            self._publish(msg)

    # -- readings ---------------------------------------------------------------------------

    def _on_reading(self, msg, info):
        self._ingest(msg, info)
        # Take what else has arrived in this one dispatch: an executor round trip costs far
        # more CPU than a reading, so a burst is drained here instead of one per dispatch.
        subscription = self._readings_sub
        for _ in range(MAX_READINGS_PER_DISPATCH):
            try:
                with subscription.handle:
                    taken = subscription.handle.take_message(SingularReading, False)
            except Exception:   # the subscription is being destroyed: shutting down
                return
            if taken is None:
                return
            self._ingest(*taken)

    def _ingest(self, msg, info):
        """Check one SingularReading and queue it for the dataset, counting what happens."""
        self.received += 1
        stream = info.get('publisher_gid') if isinstance(info, dict) else None
        observation = self.sequences.observe(_stream_key(stream), msg.sequence)
        if observation.missing:
            self.get_logger().warning(observation.note)
        elif observation.note:
            self.get_logger().info(observation.note)
        stamp = msg.header.stamp
        # 0 is the message default, what a detector that does not fill peak_std sends: a fit
        # of noisy samples never has an error of exactly 0 m, so it is stored as unknown.
        peak_std = None if msg.peak_std == 0.0 else msg.peak_std
        try:
            reading = checked_reading(msg.released_joint, msg.position,
                                      (stamp.sec, stamp.nanosec), msg.fit_rms,
                                      msg.samples_used, self.position_limits, peak_std)
        except ValueError as error:
            reason = re.match(r'[a-z_.]*', str(error)).group() or 'invalid'
            self.rejected[reason] += 1
            self.get_logger().warning(
                f'rejected singular reading (not stored): {error}; rejected so far: '
                f'{sum(self.rejected.values())}')
            return
        try:
            queued = self.ingest.submit(reading)
        except RuntimeError:   # shutting down: the writer is closed, nothing acknowledged
            self.rejected['shutting down'] += 1
            return
        if not queued:
            self.duplicates += 1
            self.get_logger().info(
                f'duplicate singular reading ignored (stamp {stamp.sec}.{stamp.nanosec:09d}, '
                f'joint {reading.released}); duplicates so far: {self.duplicates}')

    def _on_stored(self, first, readings):
        """Log and announce readings now on disk (writer thread)."""
        self.stored_now += len(readings)
        last = first + len(readings) - 1
        with self._log_lock:
            quiet = time.monotonic() - self._stored_logged_at >= STORED_LOG_INTERVAL_SEC
            if len(readings) == 1 and quiet and self._unlogged is None:
                # One at a time (a release every few seconds): each reading gets its line.
                reading = readings[0]
                locked = [round(v, 9) for i, v in enumerate(reading.q) if i != reading.released]
                self.get_logger().info(
                    f'reading {first} stored: joint {reading.released} peak '
                    f'{reading.q[reading.released]:.9f} m, locked {locked} m')
                self._stored_logged_at = time.monotonic()
            else:
                # A burst: one line per second at most (a log line costs more than a reading).
                start, _, writes = self._unlogged or (first, last, 0)
                self._unlogged = (start, last, writes + 1)
                if quiet:
                    self._log_stored()
        if not self._solve_lock.locked():
            self.publish_progress(CalibrationProgress.COLLECTING, readings=last)

    def _log_stored(self):
        """Log the readings stored since the last line, if any (caller holds _log_lock)."""
        if self._unlogged is not None:
            start, last, writes = self._unlogged
            self.get_logger().info(f'readings {start}-{last} stored ({last - start + 1} in '
                                   f'{writes} write(s), one fsync each)')
            self._unlogged = None
        self._stored_logged_at = time.monotonic()

    def _on_write_failed(self, readings, error):
        """Count and log readings whose write was rolled back (writer thread)."""
        self.rejected['write failed'] += len(readings)
        self.get_logger().error(
            f'cannot append to {self.dataset_file} ({error}): {len(readings)} reading(s) not '
            'stored; the file was rolled back to its last complete line')

    def _on_clear(self, request, response):
        if self._solve_lock.locked():
            response.success = False
            response.message = 'a calibration is running: readings not cleared; try later'
            return response
        with self._data_lock:
            self.ingest.flush(10.0)
            count = self.ingest.stored()
            try:
                archived = self.ingest.archive()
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
            return self._calibrate(request, response)
        except Exception as error:   # a bug must not kill the node: answer and log it
            self.get_logger().error('calibration crashed:\n' + traceback.format_exc())
            return self._fail(response, f'internal error: {type(error).__name__}: {error}')
        finally:
            self._solve_lock.release()

    def _answer(self, response, success, message, result=None):
        """Fill `response`: the new result's figures on success, else the kept result's."""
        response.success = success
        response.message = message
        figures = result if success else self.kept
        parameters = figures.parameters
        if isinstance(parameters, ExtendedParameters):
            # The 12-parameter fields: the nearest 12-parameter robot, with no std behind it.
            response.parameters = parameters_message(parameters.approximate_12())
            response.std_dev = parameters_message([NAN] * 12)
            response.extended_parameters = extended_message(parameters)
            response.extended_std_dev = extended_message(figures.std_dev)
        else:
            response.parameters = parameters_message(parameters)
            response.std_dev = parameters_message(figures.std_dev)
            response.extended_parameters = extended_message([NAN] * 36)
            response.extended_std_dev = extended_message([NAN] * 36)
        response.model = parameters.model.name
        response.adequate = bool(figures.adequate)
        response.chi2_per_dof = (float(figures.chi2_per_dof) if figures.adequate is not None
                                 else NAN)
        response.rms_residual = float(figures.rms_residual)
        response.condition_number = float(figures.condition_number)
        response.iterations = int(figures.iterations)
        response.readings_used = int(figures.readings_used)
        kind, note = absolute_reference(figures.reference)
        response.absolute_reference = kind
        response.reference_note = getattr(figures, 'reference_note', None) or note
        return response

    def _fail(self, response, message, result=None):
        message = (f'calibration failed: {message}; previous parameters kept: '
                   f'{self.kept.describe()}')
        self.get_logger().error(message)
        self.publish_progress(CalibrationProgress.FAILED, message=message,
                              rms=result.rms_residual if result else NAN,
                              readings=self._running_readings or None)
        return self._answer(response, False, message)

    def _calibrate(self, request, response):
        self._running_readings = 0
        try:
            settings = request_settings(self.settings, list(request.fixed_parameters),
                                        request.reference_file, request.references)
            stored = self.ingest.readings()
            readings, numbers = select_readings(stored, request.exclude_readings)
            model = request_model(request.model, self.model)
        except ValueError as error:
            return self._fail(response, str(error))
        self._running_readings = len(readings)
        left_out = len(stored) - len(readings)
        if len(readings) < self.min_readings:
            return self._fail(response, f'{len(readings)} readings collected, at least '
                                        f'{self.min_readings} needed (parameter min_readings)'
                              + (f'; {left_out} left out by exclude_readings' if left_out
                                 else ''))
        self.get_logger().info(f'calibrating {len(readings)} readings from '
                               f'{self.kept.source}'
                               + (f' ({left_out} left out by request)' if left_out else '')
                               + f'; model {model}; {settings.describe()}')
        self.publish_progress(CalibrationProgress.RUNNING, readings=len(readings),
                              message=f'calibrating from {self.kept.source}')
        try:
            result, choice = solve_model(solve, readings, self.current, settings, model,
                                         progress=self._on_iteration)
        except CalibrationError as error:
            bad = unproducible_numbers(self.current, readings, numbers)
            return self._fail(response, name_readings(str(error), numbers)
                              + (f'; {exclusion_hint(bad)}' if bad else ''))
        except _Cancelled:
            return self._fail(response, 'cancelled: the node is shutting down')
        details = '; '.join([name_readings(result.message, numbers)] + result.warnings
                            + ([choice] if choice else []))
        if not result.success:
            return self._fail(response, details, result)
        if self.output_file:
            try:
                write_calibrated_yaml(self.output_file, result, settings, self.dataset_file,
                                      self.kept.source)
            except OSError as error:
                return self._fail(response, f'converged, but output_file {self.output_file} '
                                            f'could not be written: {error}', result)
        self.kept = KeptCalibration.from_result(
            result, f'the calibration of {self.output_file}' if self.output_file
            else 'the previous calibration')
        self.calibrations += 1
        if isinstance(result.parameters, ExtendedParameters):
            self._extended_pub.publish(extended_message(result.parameters))
        else:
            self._parameters_pub.publish(parameters_message(result.parameters))
        message = (f'calibrated from {result.readings_used} readings in {result.iterations} '
                   f'iterations (model {result.parameters.model.name}): RMS residual '
                   f'{result.rms_residual * 1e6:.4g} um, condition '
                   f'number {result.condition_number:.4g}, absolute reference: '
                   f'{result.reference}; {details}'
                   + (f'; wrote {self.output_file}' if self.output_file else ''))
        self.get_logger().info(message)
        cost = reading_cost(result.readings_used, result.rms_residual)
        self.publish_progress(CalibrationProgress.SUCCEEDED, result.iterations, cost,
                              result.rms_residual, message, readings=result.readings_used)
        return self._answer(response, True, message, result)

    def _on_verify(self, request, response):
        """Test the request's readings against output_file; they are not stored."""
        from prs3_calibration.service.verify import VerificationError, verify_file

        try:
            result = verify_file(
                self.output_file, [(r.released_joint, r.position) for r in request.readings],
                request.noise_std, request.false_alarm_rate)
        except VerificationError as error:
            response.success, response.message = False, f'verification not run: {error}'
            self.get_logger().error(response.message)
            return response
        except Exception as error:   # a bug must not kill the node: answer and log it
            self.get_logger().error('verification crashed:\n' + traceback.format_exc())
            response.success = False
            response.message = f'internal error: {type(error).__name__}: {error}'
            return response
        response.success, response.drifted, response.message = True, result.drifted, \
            result.message
        response.statistic, response.threshold = result.statistic, result.threshold
        response.p_value, response.position_shift = result.p_value, result.position_shift
        response.likely_parameters = [c.name for c in result.candidates[:3]]
        response.likely_changes = [c.change for c in result.candidates[:3]]
        text = (f'verification of {len(request.readings)} readings against '
                f'{self.output_file}: {result.message}')
        # rclpy ties a severity to each logging call site: one call per severity.
        if result.drifted:
            self.get_logger().warning(text)
        else:
            self.get_logger().info(text)
        return response

    def _on_iteration(self, iteration, weighted_cost, rms):
        if self.stopping.is_set():
            raise _Cancelled()
        cost = reading_cost(self._running_readings, rms)
        self.publish_progress(CalibrationProgress.RUNNING, iteration, cost, rms,
                              readings=self._running_readings)

    def close(self):
        """Cancel a running calibration (at its next iteration) and commit queued readings."""
        self.stopping.set()
        if not self.ingest.close(10.0):
            self.get_logger().error('the dataset writer did not finish within 10 s')
        with self._log_lock:
            self._log_stored()

    def summary(self):
        """Return a one-line account of the readings received, stored, rejected and missing."""
        reasons = ', '.join(f'{reason}: {count}' for reason, count
                            in sorted(self.rejected.items()))
        return (f'readings received: {self.received}, stored: {self.stored_now} (dataset now '
                f'{len(self.dataset)}), rejected: {sum(self.rejected.values())}'
                + (f' ({reasons})' if reasons else '')
                + f', duplicates ignored: {self.duplicates}, missing (gaps in the reading '
                  f'numbers): {self.sequences.missing}, successful calibrations: '
                  f'{self.calibrations}')


def _stream_key(gid):
    """Return a hashable publisher identity from a MessageInfo publisher GID (None: one)."""
    if gid is None:
        return None
    if isinstance(gid, dict):
        gid = gid.get('data', gid.get('gid'))
    try:
        return bytes(gid)
    except (TypeError, ValueError):
        return repr(gid)


def name_readings(message, numbers):
    """
    Return `message` with each 'readings [i, ...]' (0-based, of those used) given its numbers.

    The solver names readings by their position among those used; a request excludes by the
    dataset's reading numbers, which differ once some are left out.
    """
    def numbered(match):
        try:
            listed = [numbers[int(i)] for i in match.group(1).split(',') if i.strip()]
        except (IndexError, ValueError):
            return match.group(0)
        return (f'{match.group(0)} (dataset reading numbers {", ".join(map(str, listed))}; '
                f'request exclude_readings leaves them out)')

    return re.sub(r'readings \[([0-9, ]+)\]', numbered, message)


def main(args=None):
    """Run the calibrator node until SIGINT or SIGTERM; return the exit status."""
    # Threads: one for a running calibration, others for readings, refusals and clear.
    return run_node('calibrator', CalibratorNode, lambda _: MultiThreadedExecutor(num_threads=4),
                    args)


if __name__ == '__main__':
    sys.exit(main())
