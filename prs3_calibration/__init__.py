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

# Exported names -> the module that defines them, imported on first use (PEP 562), so
# that a node importing one subpackage (a detector needs no solver) starts in seconds.
_EXPORTS = {
    'prs3_calibration.core.calibration': (
        'calibrate', 'CalibrationError', 'CalibrationResult', 'Reading'),
    'prs3_calibration.core.references': (
        'HeightReference', 'load_references', 'PointReference'),
    'prs3_calibration.core.kinematics': (
        'Assembly', 'forward_kinematics', 'inverse_kinematics', 'KinematicsError',
        'NoAssemblyError', 'UnreachablePoseError'),
    'prs3_calibration.core.model': ('KinematicParameters', 'PARAMETER_NAMES'),
    'prs3_calibration.core.plan': ('Plan',),
    'prs3_calibration.core.planning': (
        'AccuracyPrediction', 'candidate_configurations', 'grid_plan', 'optimal_plan',
        'paper_plan', 'predict_accuracy'),
    'prs3_calibration.core.pose_error': ('pose_error', 'PoseError'),
    'prs3_calibration.core.singularity': (
        'Folds', 'NoSingularityError', 'singular_reading', 'singular_reading_bisection',
        'singular_reading_derivatives', 'solve_folds', 'trace_release'),
    'prs3_calibration.detection.detector': ('DetectedReading', 'SingularityDetector'),
    'prs3_calibration.simulation.plan_run': ('simulate_plan',),
    'prs3_calibration.simulation.simulator': (
        'ReleaseOutcome', 'ReleaseResult', 'simulate_release', 'SimulationError'),
}
_MODULE_OF = {name: module for module, names in _EXPORTS.items() for name in names}


def __getattr__(name):
    """Import an exported name from its module on first use."""
    module = _MODULE_OF.get(name)
    if module is None:
        raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
    import importlib

    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


__version__ = '0.1.0'

__all__ = [
    'AccuracyPrediction', 'Assembly', 'calibrate', 'CalibrationError', 'CalibrationResult',
    'candidate_configurations', 'DetectedReading', 'Folds', 'forward_kinematics', 'grid_plan',
    'HeightReference', 'inverse_kinematics', 'KinematicParameters', 'KinematicsError',
    'load_references', 'NoAssemblyError', 'NoSingularityError', 'optimal_plan', 'paper_plan',
    'PARAMETER_NAMES', 'Plan', 'PointReference', 'pose_error', 'PoseError', 'predict_accuracy',
    'Reading', 'singular_reading', 'singular_reading_bisection', 'singular_reading_derivatives',
    'SingularityDetector', 'solve_folds', 'trace_release', 'UnreachablePoseError',
    'ReleaseOutcome', 'ReleaseResult', 'simulate_plan', 'simulate_release', 'SimulationError',
]
