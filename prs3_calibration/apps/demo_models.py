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
The demo's robots and the figures of each model it fits, against the simulated truth.

A robot is named (``simulated``: matches the 12-parameter model; ``manufactured``: machining
errors beyond it) or given as a truth YAML of either model. Each fitted model gets its adequacy
verdict, its gauge-aligned parameter errors (estimate and truth both mapped to the gauge
convention of core.gauge with the calibrator's reference values, which removes the rigid motions
and rail slides encoder readings cannot see) and its platform position error over the working
space, absolute and gauge-aligned (docs/design.md section 8). No rclpy here.
"""

from dataclasses import dataclass
import math
from pathlib import Path

import numpy as np
from prs3_calibration.core.extended_model import EXTENDED_MODEL, load_parameters
from prs3_calibration.core.gauge import GAUGE_HELD, gauge_representative
from prs3_calibration.core.pose_error import pose_error
from prs3_calibration.service.paths import config_file

#: Named robots of the demo: (truth file in config/, what it is).
ROBOTS = {
    'simulated': ('simulated_robot.yaml', 'the simulated robot, a few mm / tenths of a degree '
                  'off nominal; it matches the 12-parameter model'),
    'manufactured': ('manufactured_robot.yaml', 'the simulated robot as built: machining '
                     'errors beyond the 12 parameters (+-0.1 mm rail points and platform '
                     'joints, +-0.05 deg revolute axes)'),
}
#: Plan the package recommends per truth model: the default plan identifies the 12 parameters,
#: the extended plan all 21 identifiable combinations of the extended model.
DEFAULT_PLANS = {'12': 'demo_plan.yaml', 'extended': 'extended_plan.yaml'}
#: Models the demo fits by default, per truth model, in the order they are requested.
DEFAULT_MODELS = {'12': ('12',), 'extended': ('12', 'extended')}
MODEL_LABELS = {'12': '12-parameter', 'extended': 'extended'}
#: The extended parameters the gauge convention leaves free: what readings identify.
IDENTIFIABLE = tuple(n for n in EXTENDED_MODEL.parameter_names if n not in GAUGE_HELD)


@dataclass(frozen=True)
class DemoRobot:
    """The demo's simulated truth: `name` as chosen, its YAML `path`, `truth` parameters."""

    name: str
    path: Path
    truth: object
    description: str


def resolve_robot(choice):
    """
    Return the :class:`DemoRobot` for `choice`: a name of ROBOTS or a truth YAML path.

    Raises ValueError naming the accepted names, or what is wrong with the file.
    """
    choice = str(choice)
    if choice in ROBOTS:
        filename, description = ROBOTS[choice]
        path = config_file(filename)
    else:
        path = Path(choice)
        if not path.is_file():
            raise ValueError(f'--robot: {choice!r} is neither a robot name ('
                             + ', '.join(ROBOTS) + ') nor an existing truth YAML file')
        description = f'the robot of {path}'
    try:
        truth = load_parameters(path)
    except (OSError, ValueError) as error:
        raise ValueError(f'--robot {choice}: {error}') from None
    return DemoRobot(choice, Path(path), truth, description)


def aligned(params, reference):
    """Return `params` (either model) as its extended gauge representative at `reference`."""
    return gauge_representative(params, reference=reference)


def identifiable_errors(estimate, truth, reference):
    """
    Return {name: estimate - truth} (rad, m) of the identifiable extended parameters.

    Both robots are mapped to the gauge convention with `reference`'s d01, p1_x and p2_y, so
    what remains is what the readings determine (a 12-parameter estimate is embedded first).
    """
    hat = aligned(estimate, reference).as_vector()
    true = aligned(truth, reference).as_vector()
    return {n: float(hat[i] - true[i]) for i, n in enumerate(EXTENDED_MODEL.parameter_names)
            if n in IDENTIFIABLE}


def identifiable_std(estimate, std_dev, reference):
    """
    Return {name: std} (rad, m) of the identifiable parameters of an extended estimate.

    The calibrator's extended estimate is already in the convention at `reference` (nominal
    p1_x, p2_y; d01 nominal or homing), so its standard deviations apply to the aligned values.
    Returns {} for a 12-parameter estimate (its standard deviations are of other parameters).
    """
    if std_dev is None or getattr(estimate, 'model', None) is not EXTENDED_MODEL:
        return {}
    std = np.asarray(std_dev, dtype=float)
    return {n: float(std[i]) for i, n in enumerate(EXTENDED_MODEL.parameter_names)
            if n in IDENTIFIABLE}


@dataclass
class ModelOutcome:
    """
    One model the demo asked the calibrator for, with its figures against the truth.

    `model` '12' or 'extended'; `success` the calibrator's answer; `message` its message;
    `adequate` (bool or None: precision unknown) and `chi2_per_dof` of the fit; `parameters`
    and `std_dev` (vector, rad / m) of the fit, None when there is no fit; `kept` True when
    the calibrator kept these parameters (success), False when it refused the fit and kept the
    previous ones (then the fit's figures come from the offline solve of the same dataset);
    `pose` the PoseError of the fit against the truth (None without a fit); `errors` and
    `std` the identifiable parameter errors / std devs (name -> rad or m).
    """

    model: str
    success: bool
    message: str
    adequate: object = None
    chi2_per_dof: float = math.nan
    parameters: object = None
    std_dev: object = None
    kept: bool = False
    pose: object = None
    errors: dict = None
    std: dict = None

    @property
    def label(self):
        """Return the model's name for people ('12-parameter' or 'extended')."""
        return MODEL_LABELS.get(self.model, self.model)

    def summary(self):
        """Return the JSON entry of this model (SI units; NaN and missing as null)."""
        def number(value):
            return float(value) if value is not None and math.isfinite(value) else None
        pose = self.pose
        return {
            'success': bool(self.success),
            'adequate': None if self.adequate is None else bool(self.adequate),
            'chi2_per_dof': number(self.chi2_per_dof),
            'pose_error_after': number(pose.rms_position) if pose else None,
            'pose_error_after_aligned': number(pose.rms_position_aligned) if pose else None,
            'pose_error_after_relative': number(pose.rms_position_relative) if pose else None,
            'kept_by_calibrator': bool(self.kept),
            'message': self.message,
            'parameter_names': list(self.parameters.model.parameter_names)
            if self.parameters is not None else None,
            'estimate': self.parameters.as_vector().tolist()
            if self.parameters is not None else None,
            'std_dev': (np.asarray(self.std_dev, dtype=float).tolist()
                        if self.std_dev is not None else None),
            'identifiable_errors': self.errors,
        }


def evaluate(outcome, truth, reference):
    """Fill `outcome`'s pose error and identifiable errors against `truth`; return it."""
    if outcome.parameters is None:
        return outcome
    outcome.pose = pose_error(outcome.parameters, truth)
    outcome.errors = identifiable_errors(outcome.parameters, truth, reference)
    outcome.std = identifiable_std(outcome.parameters, outcome.std_dev, reference)
    return outcome
