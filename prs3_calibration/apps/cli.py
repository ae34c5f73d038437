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
The ``prs3-calib`` command line: offline solve and plan, the calibrator's client, the demo.

``solve`` and ``plan`` need no ROS; ``calibrate``, ``watch`` and ``demo`` import rclpy only
when run. Exit status: 0 success, 1 failure, 2 bad usage. ROS arguments for the client
commands go last, after ``--ros-args`` (e.g. ``--ros-args -r __ns:=/robot``).
"""

import argparse
from pathlib import Path
import sys

from prs3_calibration.apps.argument_types import finite_number, positive_int
from prs3_calibration.apps.field_commands import add_field_commands, FIELD_COMMANDS
from prs3_calibration.apps.field_commands import FieldCommandError
from prs3_calibration.core.model import PARAMETER_NAMES

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2
#: The demo's named robots (apps.demo_models.ROBOTS, not imported here: the client commands
#: start without the demo's imports).
DEMO_ROBOTS = {
    'simulated': 'matches the 12-parameter model',
    'manufactured': 'machining errors beyond the 12 parameters',
}
#: Most releases `plan` optimises (~0.3 s of CPU a release here, so a few minutes at most).
MAX_PLAN_COUNT = 1000


class CommandError(Exception):
    """A command could not do its job; the message says why (exit status 1)."""


#: A length in metres; a time scale (simulated seconds per wall second); a duration.
_length = finite_number('a length in metres', 'a finite length >= 0 m', lambda v: v >= 0.0)
_time_scale = finite_number('a number', 'a finite number >= 0', lambda v: v >= 0.0)
_seconds = finite_number('seconds', '> 0 s', lambda v: v > 0.0)


def _demo_robot(text):
    """Return a demo robot choice: a name of DEMO_ROBOTS or an existing truth YAML path."""
    if text in DEMO_ROBOTS or Path(text).is_file():
        return text
    raise argparse.ArgumentTypeError(f'expected {", ".join(DEMO_ROBOTS)} or a truth YAML '
                                     f'file, got {text!r}')


def _add_fix(parser, help_text):
    parser.add_argument(
        '--fix', nargs='+', action='extend', default=[], metavar='NAME',
        choices=PARAMETER_NAMES, help=help_text + ' (from: ' + ' '.join(PARAMETER_NAMES) + ')')


def build_parser():
    """Return the argparse parser of ``prs3-calib``."""
    parser = argparse.ArgumentParser(
        prog='prs3-calib',
        description='Self-calibration of a 3-PRS parallel manipulator from singular readings '
                    '(encoder values where a released joint stops at a direct kinematic '
                    'singularity). Lengths in metres, angles in radians unless stated.',
        epilog='Client commands (calibrate, watch) take ROS arguments last, after --ros-args.')
    commands = parser.add_subparsers(dest='command', metavar='COMMAND', required=True)

    demo = commands.add_parser(
        'demo', help='run the simulated end-to-end calibration (three nodes over DDS)',
        description='Start driver_sim, detector and calibrator on an isolated ROS domain, run '
                    'the measurement plan on the simulated robot, calibrate (one call per '
                    'model), print the verdicts, the gauge-aligned parameter errors against '
                    'the simulated truth and the pose error before and after, absolute and '
                    'gauge-aligned, write plots, stop everything. Absolute reference: the '
                    "simulated robot's d01, as a homing measurement would give it.")
    demo.add_argument('--robot', type=_demo_robot, default='simulated', metavar='ROBOT',
                      help='the simulated truth: ' + '; '.join(
                          f'{name} ({description})' for name, description
                          in DEMO_ROBOTS.items())
                      + '; or a truth YAML of either model (default: simulated)')
    demo.add_argument('--models', nargs='+', choices=('12', 'extended'), metavar='MODEL',
                      help="models to ask the calibrator for, in order: '12', 'extended' "
                           '(default: 12 for a 12-parameter truth, 12 then extended for a '
                           'robot with errors beyond the 12 parameters)')
    demo.add_argument('--noise', type=_length, default=1e-6, metavar='STD',
                      help='encoder noise standard deviation, m (default 1e-6)')
    demo.add_argument('--resolution', type=_length, default=1e-7, metavar='STEP',
                      help='encoder quantisation step, m (default 1e-7; 0 = none)')
    demo.add_argument('--plan', metavar='FILE',
                      help='plan YAML (default: the installed config/demo_plan.yaml for a '
                           '12-parameter truth, config/extended_plan.yaml, the plan '
                           'recommended for the extended model, otherwise)')
    demo.add_argument('--time-scale', type=_time_scale, default=2.0, metavar='X',
                      help='simulated seconds per wall second (default 2; 0: as fast as '
                           'driver_sim can publish, faster than the detector keeps up)')
    demo.add_argument('--out', metavar='DIR',
                      help='keep the dataset, calibrated YAML, plots and logs in DIR '
                           '(default: a new temporary folder, kept; its path is printed)')
    demo.add_argument('--json', metavar='PATH', help='also write the summary as JSON to PATH')
    demo.add_argument('--no-reference', action='store_true',
                      help='calibrate without the d01 homing reference (shows the weak '
                           'vertical direction)')
    demo.add_argument('--timeout', type=_seconds, default=600.0, metavar='S',
                      help='give up if the plan has not finished after S wall seconds')
    demo.add_argument('--seed', type=int, default=1, help='encoder noise seed (default 1)')

    calibrate = commands.add_parser(
        'calibrate', help="call the calibrator's calibrate service and print the result",
        description='Ask the running calibrator node to identify the parameters from the '
                    'readings it has collected; progress is echoed while it runs.')
    _add_fix(calibrate, "hold these parameters (default: the node's fixed_parameters)")
    calibrate.add_argument('--wait', type=_seconds, default=10.0, metavar='S',
                           help='wait up to S s for the service to appear (default 10)')
    calibrate.add_argument('--timeout', type=_seconds, default=300.0, metavar='S',
                           help='wait up to S s for the answer (default 300)')
    calibrate.add_argument('--quiet', action='store_true', help='do not echo progress')

    watch = commands.add_parser(
        'watch', help='echo calibration/progress',
        description='Print every CalibrationProgress message of the calibrator until Ctrl-C.')
    watch.add_argument('--until-done', action='store_true',
                       help='exit after the next finished calibration (0 if it succeeded, 1 '
                            'if it failed)')
    watch.add_argument('--timeout', type=_seconds, metavar='S',
                       help='exit with status 1 after S s')

    solve = commands.add_parser(
        'solve', help='calibrate a saved dataset offline (no ROS), as the node would',
        description='Identify the parameters from a calibrator dataset (JSON Lines). With '
                    'the settings and initial parameters the node used, the result is '
                    "identical to the node's.")
    solve.add_argument('dataset', metavar='DATASET', help='JSON Lines dataset of readings')
    solve.add_argument('--nominal', metavar='FILE',
                       help='initial parameters YAML (default: the installed '
                            'config/nominal_robot.yaml)')
    _add_fix(solve, 'hold these parameters at their initial values (give DATASET first)')
    solve.add_argument('--references', metavar='FILE',
                       help='absolute references YAML (priors: e.g. a homing d01; heights; '
                            'points: platform x, y, z)')
    solve.add_argument('--noise', type=_length, metavar='STD',
                       help='encoder noise std, m (default: unknown, covariance scaled by '
                            'the fit)')
    solve.add_argument('--max-iterations', type=positive_int, default=None, metavar='N',
                       help='LM iterations allowed (default 100)')
    solve.add_argument('--out', metavar='FILE', help='write the calibrated parameters YAML')

    plan = commands.add_parser(
        'plan', help='write an optimal measurement plan YAML',
        description='Choose releases that minimise the predicted RMS platform position error '
                    'over the working space (greedy + exchange) and print the prediction.')
    plan.add_argument('--count', type=_plan_count, default=48, metavar='N',
                      help=f'number of releases, 1 to {MAX_PLAN_COUNT} (default 48)')
    _add_fix(plan, 'parameters known beforehand (default: d01, the homing reference)')
    plan.add_argument('--noise', type=_length, default=1e-6, metavar='STD',
                      help='encoder noise std the plan is optimised for, m (default 1e-6)')
    plan.add_argument('--nominal', metavar='FILE',
                      help='parameters to plan for (default: config/nominal_robot.yaml)')
    plan.add_argument('--out', metavar='FILE', required=True, help='plan YAML to write')
    add_field_commands(commands)
    return parser


def _plan_count(text):
    value = positive_int(text)
    if value > MAX_PLAN_COUNT:
        raise argparse.ArgumentTypeError(f'must be <= {MAX_PLAN_COUNT} releases (the plan '
                                         f'search grows with the count), got {value}')
    return value


def _checked_out(path, what):
    """Return `path` once it can be written (its folder must exist), else raise CommandError."""
    from prs3_calibration.service.paths import checked_writable

    try:
        return checked_writable(path, what)
    except ValueError as error:
        raise CommandError(str(error)) from None


class _Progress:
    """A one-line progress display on a terminal (stderr); silent when not a terminal."""

    def __init__(self, label, stream=None):
        self.label = label
        self.stream = sys.stderr if stream is None else stream
        self.shown = -1

    def __call__(self, done, total):
        if not self.stream.isatty():
            return
        percent = int(100 * done / total)
        if percent != self.shown:
            self.shown = percent
            end = '\n' if done >= total else ''
            self.stream.write(f'\r{self.label}: {percent:3d} % ({done}/{total}){end}')
            self.stream.flush()


def _nominal(path):
    from prs3_calibration.core.model import KinematicParameters
    from prs3_calibration.service.paths import config_file

    try:
        return KinematicParameters.from_yaml(path or config_file('nominal_robot.yaml'))
    except (ValueError, FileNotFoundError) as error:
        raise CommandError(str(error)) from None


def run_solve(args):
    """Calibrate a dataset offline; print the table and figures."""
    from prs3_calibration.apps.report import parameter_table, result_summary
    from prs3_calibration.core.calibration import CalibrationError
    from prs3_calibration.service.dataset import DatasetError, load_readings
    from prs3_calibration.service.paths import config_file
    from prs3_calibration.service.solve import DEFAULT_MAX_ITERATIONS, solve, solve_settings
    from prs3_calibration.service.solve import write_calibrated_yaml

    if args.out:
        _checked_out(args.out, 'parameters file')
    initial = _nominal(args.nominal)
    try:
        settings = solve_settings(args.fix, args.references, args.noise,
                                  args.max_iterations or DEFAULT_MAX_ITERATIONS)
        readings = load_readings(args.dataset)
    except (ValueError, DatasetError) as error:
        raise CommandError(str(error)) from None
    print(f'{len(readings)} readings from {args.dataset}; {settings.describe()}')
    try:
        result = solve(readings, initial, settings)
    except CalibrationError as error:
        raise CommandError(f'calibration failed: {error}') from None
    print(parameter_table(result.parameters.as_vector(), result.std_dev,
                          initial.as_vector(), initial_label='initial', fixed=settings.fixed))
    print(result_summary(result))
    if not result.success:
        raise CommandError('calibration failed: ' + result.message)
    if args.out:
        write_calibrated_yaml(args.out, result, settings, args.dataset,
                              args.nominal or config_file('nominal_robot.yaml'))
        print(f'wrote {args.out}')
    return EXIT_OK


def run_plan(args):
    """Write an optimal plan and print its predicted accuracy."""
    from prs3_calibration.core.planning import optimal_plan, predict_accuracy

    params = _nominal(args.nominal)
    fixed = tuple(args.fix) or ('d01',)
    noise = args.noise or None
    if noise is None:
        raise CommandError('--noise must be > 0 m to optimise a plan')
    _checked_out(args.out, 'plan file')
    print(f'choosing {args.count} releases for {params} with {", ".join(fixed)} known, '
          f'{noise:.3g} m encoder noise ...', flush=True)
    try:
        plan = optimal_plan(params, args.count, noise, fixed=fixed,
                            progress=_Progress('optimising the plan'))
        prediction = predict_accuracy(plan, params, noise, fixed=fixed)
    except ValueError as error:
        raise CommandError(f'no plan: {error}') from None
    plan.to_yaml(args.out)
    print(f'wrote {args.out}: {len(plan)} releases; predicted RMS platform position error '
          f'{prediction.position_rms * 1e6:.3g} um ({prediction.position_rms_relative * 1e6:.3g}'
          f' um without the common vertical offset), condition number '
          f'{prediction.condition_number:.4g}')
    return EXIT_OK


def run_calibrate(args, ros_args):
    """Call the calibrate service, echoing progress; print the result."""
    from prs3_calibration.apps.report import parameter_table
    from prs3_calibration.ros.client import (
        format_progress, parameters_vector, RosSession, ServiceUnavailable)

    with RosSession(ros_args=ros_args) as session:
        if not args.quiet:
            session.subscribe_progress(lambda msg: print(format_progress(msg), flush=True))
        try:
            response = session.calibrate(args.fix, args.wait, args.timeout)
        except ServiceUnavailable as error:
            raise CommandError(str(error)) from None
        session.spin_for(0.1)      # let the last progress messages through
    print(('calibration succeeded: ' if response.success else '')
          + response.message)
    if response.success:
        print(parameter_table(parameters_vector(response.parameters),
                              parameters_vector(response.std_dev), fixed=args.fix))
        print(f'RMS residual {response.rms_residual * 1e6:.4g} um, condition number '
              f'{response.condition_number:.4g}, {response.iterations} iterations, '
              f'{response.readings_used} readings')
    return EXIT_OK if response.success else EXIT_FAILED


def run_watch(args, ros_args):
    """Echo calibration progress."""
    from prs3_calibration.ros.client import FINISHED_STATES, format_progress, RosSession
    from prs3_calibration_msgs.msg import CalibrationProgress

    finished = []

    def on_progress(msg):
        print(format_progress(msg), flush=True)
        if msg.state in FINISHED_STATES:
            finished.append(msg.state)

    with RosSession(ros_args=ros_args) as session:
        session.subscribe_progress(on_progress)
        done = session.spin_until(lambda: args.until_done and finished, args.timeout)
    if not done:
        if args.timeout is None:
            return EXIT_OK
        raise CommandError(f'no finished calibration within {args.timeout:g} s'
                           if args.until_done else f'stopped after {args.timeout:g} s')
    return EXIT_OK if finished[-1] == CalibrationProgress.SUCCEEDED else EXIT_FAILED


def run_field(args):
    """Run a recorded-bag or verification command (detect, record-sim, verify, verify-plan)."""
    try:
        return FIELD_COMMANDS[args.command](args)
    except (ValueError, FileNotFoundError, FieldCommandError) as error:
        raise CommandError(str(error)) from None


def run_demo(args):
    """Run the simulated end-to-end calibration."""
    from prs3_calibration.apps.demo import DemoError, run

    try:
        return EXIT_OK if run(args) else EXIT_FAILED
    except DemoError as error:
        raise CommandError(str(error)) from None


def main(argv=None):
    """Run ``prs3-calib`` with `argv` (default: the command line); return the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    ros_args = []
    if '--ros-args' in argv:
        split = argv.index('--ros-args')
        argv, ros_args = argv[:split], argv[split:]
    args = build_parser().parse_args(argv)     # exits 2 with a message on bad usage
    try:
        if args.command == 'solve':
            return run_solve(args)
        if args.command == 'plan':
            return run_plan(args)
        if args.command == 'calibrate':
            return run_calibrate(args, ros_args)
        if args.command == 'watch':
            return run_watch(args, ros_args)
        if args.command in FIELD_COMMANDS:
            return run_field(args)
        return run_demo(args)
    except CommandError as error:
        print(f'prs3-calib {args.command}: error: {error}', file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        print(f'prs3-calib {args.command}: interrupted', file=sys.stderr)
        return 130


if __name__ == '__main__':
    sys.exit(main())
