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
Self-calibration of 3-PRS parallel manipulators through direct kinematic singularities.

The core (everything but :mod:`prs3_calibration.ros`) is pure numpy/scipy and never imports
rclpy.
"""

from prs3_calibration.core.calibration import (
    calibrate, CalibrationError, CalibrationResult, HeightReference, load_references, Reading)
from prs3_calibration.core.kinematics import (
    Assembly, forward_kinematics, inverse_kinematics, KinematicsError, NoAssemblyError,
    UnreachablePoseError)
from prs3_calibration.core.model import KinematicParameters, PARAMETER_NAMES
from prs3_calibration.core.plan import Plan
from prs3_calibration.core.planning import (
    AccuracyPrediction, candidate_configurations, grid_plan, optimal_plan, paper_plan, PoseError,
    predict_accuracy, validate)
from prs3_calibration.core.singularity import (
    Folds, NoSingularityError, singular_reading, singular_reading_bisection,
    singular_reading_derivatives, solve_folds, trace_release)
from prs3_calibration.detection.detector import DetectedReading, SingularityDetector
from prs3_calibration.simulation.plan_run import simulate_plan
from prs3_calibration.simulation.simulator import (
    ReleaseOutcome, ReleaseResult, simulate_release, SimulationError)

__version__ = '0.1.0'

__all__ = [
    'AccuracyPrediction', 'Assembly', 'calibrate', 'CalibrationError', 'CalibrationResult',
    'candidate_configurations', 'DetectedReading', 'Folds', 'forward_kinematics', 'grid_plan',
    'HeightReference', 'inverse_kinematics', 'KinematicParameters', 'KinematicsError',
    'load_references', 'NoAssemblyError', 'NoSingularityError', 'optimal_plan', 'paper_plan',
    'PARAMETER_NAMES', 'Plan', 'PoseError', 'predict_accuracy', 'Reading', 'singular_reading',
    'singular_reading_bisection', 'singular_reading_derivatives', 'SingularityDetector',
    'solve_folds', 'trace_release', 'UnreachablePoseError', 'validate',
    'ReleaseOutcome', 'ReleaseResult', 'simulate_plan', 'simulate_release', 'SimulationError',
]
