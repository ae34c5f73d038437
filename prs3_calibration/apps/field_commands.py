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
``prs3-calib`` commands for a robot in the field: recorded bags and verification (no ROS).

``detect`` turns a recorded bag into the calibrator's dataset; ``record-sim`` records a
simulated plan run as a bag; ``verify`` tests new readings against a calibrated YAML;
``verify-plan`` proposes the releases of such a check. Each ``run_*`` returns an exit status
(0 success; 1 failure, including "drifted"), raising ValueError subclasses for failures.
"""

import argparse
import math
import os
import sys

from prs3_calibration.apps.argument_types import finite_number, positive_int
from prs3_calibration.core.model import ANGLE_PARAMETERS, PARAMETER_NAMES


class FieldCommandError(Exception):
    """A field command could not do its job; the message says why (exit status 1)."""


def _positive(expected):
    return finite_number(expected, '> 0', lambda value: value > 0.0)


_fraction = finite_number('a probability', 'in (0, 0.5)', lambda value: 0.0 < value < 0.5)
_power = finite_number('a probability', 'in [0.5, 1)', lambda value: 0.5 <= value < 1.0)


def _change(text):
    """Parse NAME=VALUE (m or rad; a 'deg' or 'um' suffix converts) into (name, value)."""
    name, _, value = text.partition('=')
    if name not in PARAMETER_NAMES:
        raise argparse.ArgumentTypeError(f'expected NAME=VALUE with NAME one of '
                                         f'{" ".join(PARAMETER_NAMES)}, got {text!r}')
    factor = 1.0
    for suffix, scale in (('deg', math.pi / 180.0), ('um', 1e-6), ('mm', 1e-3)):
        if value.endswith(suffix):
            value, factor = value[:-len(suffix)], scale
    try:
        number = float(value) * factor
    except ValueError:
        raise argparse.ArgumentTypeError(f'{name}: expected a number (m or rad, or with a '
                                         f'deg / um / mm suffix), got {value!r}') from None
    if not math.isfinite(number) or number == 0.0:
        raise argparse.ArgumentTypeError(f'{name}: the change must be finite and non-zero')
    return name, number


def add_field_commands(commands):
    """Add the detect, record-sim, verify and verify-plan sub-parsers to `commands`."""
    detect = commands.add_parser(
        'detect', help='detect singular readings in a recorded bag (no ROS)',
        description='Read sensor_msgs/JointState from a rosbag2 bag (folder or .mcap, MCAP '
                    "storage), run the detector node's detection with its parameters, and "
                    "write the calibrator's dataset (JSON Lines) for `prs3-calib solve`.")
    detect.add_argument('bag', metavar='BAG', help='bag folder (metadata.yaml + MCAP) or .mcap')
    detect.add_argument('--out', required=True, metavar='FILE',
                        help='dataset to write (JSON Lines; must not exist unless --append)')
    detect.add_argument('--append', action='store_true',
                        help='add to an existing dataset (a reading already there is skipped)')
    detect.add_argument('--topic', default='/joint_states', help='JointState topic '
                        '(default /joint_states)')
    detect.add_argument('--params', metavar='FILE',
                        help='detector parameter file (default: the installed '
                             'config/detector.yaml, as the node uses)')
    detect.add_argument('--keep-going', action='store_true',
                        help='on header stamps that do not increase, go on as the detector node '
                             'does, instead of stopping there')
    detect.add_argument('--quiet', action='store_true', help='no progress on stderr')

    record = commands.add_parser(
        'record-sim', help='record a simulated plan run as a rosbag2 MCAP bag',
        description='Simulate the plan on the simulated robot (as driver_sim does) and write '
                    'its joint_states stream into a new bag folder that `ros2 bag play` '
                    'replays and `prs3-calib detect` reads.')
    record.add_argument('bag', metavar='BAG', help='bag folder to create (must not exist)')
    record.add_argument('--plan', metavar='FILE',
                        help='plan YAML (default: the installed config/demo_plan.yaml)')
    record.add_argument('--robot', metavar='FILE',
                        help='robot parameters (default: config/simulated_robot.yaml)')
    record.add_argument('--noise', type=_positive('a length in metres'), default=1e-6,
                        metavar='STD', help='encoder noise std, m (default 1e-6)')
    record.add_argument('--resolution', type=_positive('a length in metres'), default=1e-7,
                        metavar='STEP', help='encoder quantisation step, m (default 1e-7)')
    record.add_argument('--rate', type=_positive('a rate in Hz'), default=1000.0,
                        metavar='HZ', help='encoder rate, Hz (default 1000)')
    record.add_argument('--seed', type=int, default=1, help='noise seed (default 1)')
    record.add_argument('--topic', default='/joint_states', help='topic (default /joint_states)')

    verify = commands.add_parser(
        'verify', help='check new readings against a calibration (still valid or drifted)',
        description='Chi-square test of new singular readings against a calibrated YAML (its '
                    'parameters and covariance): still valid or drifted, how far the pose '
                    'error moved, and the parameters most likely to have changed. Exit '
                    'status 1 when drifted.')
    verify.add_argument('calibration', metavar='CALIBRATED', help='calibrated parameters YAML')
    verify.add_argument('readings', metavar='READINGS',
                        help='dataset of the new readings (JSON Lines, e.g. from detect)')
    verify.add_argument('--noise', type=_positive('a length in metres'), metavar='STD',
                        help="readings' encoder noise std, m (default: the calibration's)")
    verify.add_argument('--false-alarm', type=_fraction, default=0.01, metavar='RATE',
                        help='probability of "drifted" for an unchanged robot (default 0.01)')

    plan = commands.add_parser(
        'verify-plan', help='propose the releases of a verification',
        description='Choose the fewest releases with which `verify` detects a given drift '
                    '(each single parameter changed so that the platform position error moves '
                    'by --drift, or the changes of --change) with the asked probability.')
    plan.add_argument('calibration', metavar='CALIBRATED', help='calibrated parameters YAML')
    plan.add_argument('--out', required=True, metavar='FILE', help='plan YAML to write')
    plan.add_argument('--drift', type=_positive('a length in metres'), default=10e-6,
                      metavar='M', help='platform position error to detect, m RMS over the '
                                        'working space (default 1e-5)')
    plan.add_argument('--change', type=_change, action='append', default=[],
                      metavar='NAME=VALUE', help='detect this single-parameter change instead '
                      '(m or rad; suffix deg, um or mm), repeatable, e.g. l1=5um gamma2=0.002deg')
    plan.add_argument('--reference-changes', action='store_true',
                      help='detect 5 um in any leg length or d0 and 0.002 deg in any rail angle')
    plan.add_argument('--candidates', metavar='PLAN',
                      help='choose among the releases of this plan YAML (default: a lattice '
                           'of feasible releases, slower)')
    plan.add_argument('--noise', type=_positive('a length in metres'), metavar='STD',
                      help="readings' encoder noise std, m (default: the calibration's)")
    plan.add_argument('--false-alarm', type=_fraction, default=0.01, metavar='RATE',
                      help='false-alarm rate of the test (default 0.01)')
    plan.add_argument('--power', type=_power, default=0.99, metavar='P',
                      help='detection probability to reach (default 0.99)')
    plan.add_argument('--max-releases', type=positive_int, default=9, metavar='N',
                      help='most releases (default 9)')


def _config(path, name):
    from prs3_calibration.service.paths import config_file

    return path or config_file(name)


def _progress_bar(label):
    last = [-1]

    def report(fraction):
        percent = int(100 * fraction)
        if percent != last[0]:
            last[0] = percent
            sys.stderr.write(f'\r{label} {percent:3d} %')
            if percent >= 100:
                sys.stderr.write('\n')
            sys.stderr.flush()
    return report


def run_detect(args):
    """Detect readings in a bag and write the dataset."""
    from pathlib import Path

    from prs3_calibration.detection.stream import detector_settings_from_yaml
    from prs3_calibration.service.bag import detect_bag
    from prs3_calibration.service.dataset import ReadingDataset

    out = Path(args.out)
    if out.exists() and not args.append:
        raise FieldCommandError(f'{out} exists: remove it or give --append')
    params = _config(args.params, 'detector.yaml')
    joint_names, settings = detector_settings_from_yaml(params)
    print(f'detecting in {args.bag} on {args.topic}, joints {list(joint_names)}, detector '
          f'parameters from {params}', flush=True)
    result = detect_bag(args.bag, args.topic, joint_names, settings,
                        progress=None if args.quiet else _progress_bar('reading'),
                        keep_going=args.keep_going)
    dataset = ReadingDataset(out)
    added = sum(dataset.add(reading) for reading in result.readings)
    print(result.stream.summary())
    for note in result.notes:
        print(f'note: {note}')
    print(f'wrote {added} readings to {out} ({len(dataset)} in the dataset)')
    if not result.complete:
        raise FieldCommandError(result.problem)
    return 0


def run_record_sim(args):
    """Record a simulated plan run as a bag."""
    from prs3_calibration.core.model import KinematicParameters
    from prs3_calibration.core.plan import Plan
    from prs3_calibration.service.bag import record_simulated_plan

    robot = KinematicParameters.from_yaml(_config(args.robot, 'simulated_robot.yaml'))
    plan = Plan.from_yaml(_config(args.plan, 'demo_plan.yaml'))
    print(f'simulating {len(plan)} releases at {args.rate:g} Hz into {args.bag} ...', flush=True)

    def progress(done, total):
        sys.stderr.write(f'\rrelease {done}/{total}')
        if done == total:
            sys.stderr.write('\n')
        sys.stderr.flush()
    summary = record_simulated_plan(
        args.bag, robot, plan, rate_hz=args.rate, topic=args.topic, progress=progress,
        encoder_resolution=args.resolution, encoder_noise_std=args.noise, seed=args.seed)
    print(f'wrote {summary["file"]}: {summary["messages"]} joint_states messages, '
          f'{summary["releases"] - len(summary["failed"])} releases passed their fold')
    for index, reason in summary['failed']:
        print(f'note: release {index} did not pass its fold: {reason}')
    return 0


def run_verify(args):
    """Verify readings against a calibration."""
    from prs3_calibration.core.verification import false_alarm_rate_at
    from prs3_calibration.service.dataset import ReadingDataset
    from prs3_calibration.service.verify import load_calibration, run_verification

    calibration = load_calibration(args.calibration)
    if not os.path.isfile(args.readings):
        raise FieldCommandError(f'{args.readings} does not exist (expected a JSON Lines '
                                'dataset, e.g. written by prs3-calib detect)')
    dataset = ReadingDataset(args.readings, repair=False)
    if not len(dataset):
        raise FieldCommandError(f'{args.readings} holds no readings')
    result = run_verification(calibration, dataset.readings, args.noise, args.false_alarm)
    print(f'{result.dof} readings from {args.readings} against {args.calibration}; reading '
          f'noise {result.noise_std:.3g} m')
    print(result.message)
    if not result.drifted:
        print(f'false-alarm rate {result.false_alarm_rate:.2%} at this noise (about '
              f'{false_alarm_rate_at(1.25, result.dof, result.false_alarm_rate):.1%} if the '
              'real noise is 25 % larger)')
    return 1 if result.drifted else 0


def run_verify_plan(args):
    """Propose a verification plan."""
    from prs3_calibration.core.plan import Plan
    from prs3_calibration.core.verification import (
        false_alarm_rate_at, pose_changes, reference_changes, verification_plan)
    from prs3_calibration.service.verify import load_calibration, verification_noise

    calibration = load_calibration(args.calibration)
    noise = verification_noise(calibration, args.noise)
    params = calibration.parameters
    if args.change:
        changes = {}
        for name, value in args.change:
            step = [0.0] * 12
            step[PARAMETER_NAMES.index(name)] = value
            shown = (f'{math.degrees(value):g} deg' if name in ANGLE_PARAMETERS
                     else f'{value * 1e6:g} um')
            changes[f'{name} {shown}'] = step
        what = 'the given changes'
    elif args.reference_changes:
        changes, what = reference_changes(), '5 um in l or d0, 0.002 deg in gamma'
    else:
        changes = pose_changes(params, args.drift)
        what = f'any one parameter moving the platform by {args.drift * 1e6:g} um RMS'
    candidates = Plan.from_yaml(args.candidates) if args.candidates else None
    print(f'planning a verification of {args.calibration} to detect {what} '
          f'({noise:.3g} m reading noise) ...', flush=True)
    proposal = verification_plan(params, calibration.covariance, noise, changes,
                                 candidates=candidates, false_alarm_rate=args.false_alarm,
                                 power=args.power, max_releases=args.max_releases)
    proposal.plan.to_yaml(args.out)
    label, weakest = proposal.weakest
    print(f'wrote {args.out}: {len(proposal.plan)} releases; least detectable: {label}, '
          f'detected with probability {weakest:.3f}'
          + ('' if proposal.reached else f' (below the asked {args.power:g}: allow more '
             'releases)'))
    for name, probability in proposal.detection.items():
        print(f'  {name:<18} detected {probability:.4f}')
    dof = len(proposal.plan)
    print(f'false-alarm rate {args.false_alarm:.2%} at {noise:.3g} m reading noise; '
          f'{false_alarm_rate_at(1.25, dof, args.false_alarm):.1%} if the real noise is 25 % '
          f'larger, {false_alarm_rate_at(1.5, dof, args.false_alarm):.1%} if 50 % larger')
    return 0 if proposal.reached else 1


#: Command name -> runner, for cli.main.
FIELD_COMMANDS = {
    'detect': run_detect,
    'record-sim': run_record_sim,
    'verify': run_verify,
    'verify-plan': run_verify_plan,
}
