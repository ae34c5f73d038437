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
Node parameters: the declared defaults agree with config/*.yaml; checks and run-time changes.

Environment checks of rclpy's parameter machinery with the package's specs, in one process
(no node processes): the calibrator's run-time parameters are checked by the same specs as at
start-up, refused while a calibration runs, and the read-only ones refused.
"""

import importlib
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
NODES = ('detector', 'driver_sim', 'calibrator')
RUN_TIME = {'noise_std', 'min_readings', 'max_iterations', 'fixed_parameters', 'reference_file',
            'model'}


def specs_of(node):
    """Return the ParameterSpec tuple of node module `node`."""
    return importlib.import_module(f'prs3_calibration.ros.{node}').PARAMETERS


def config_of(node):
    """Return (parameters dict, file text) of config/<node>.yaml."""
    path = ROOT / 'config' / f'{node}.yaml'
    text = path.read_text()
    return yaml.safe_load(text)[f'/**/{node}']['ros__parameters'], text


@pytest.mark.parametrize('node', NODES)
def test_declared_defaults_are_those_of_the_config_file(node):
    specs = {spec.name: spec for spec in specs_of(node)}
    values, text = config_of(node)
    assert set(values) <= set(specs), f'config/{node}.yaml sets undeclared parameters'
    for name, spec in specs.items():
        if spec.environment_default:
            # Computed at start-up (an installed file, $ROS_HOME): shown commented out.
            assert name not in values and f'# {name}: ' in text, name
            continue
        assert name in values, f'{name} missing from config/{node}.yaml'
        default = spec.default_value()
        assert values[name] == default and type(values[name]) is type(default), (
            name, values[name], default)


@pytest.mark.parametrize('node', NODES)
def test_every_parameter_is_described_and_checked(node):
    for spec in specs_of(node):
        assert spec.description.endswith('.') and len(spec.description) > 20, spec.name
        assert spec.checked(spec.default_value()) is not None or spec.default_value() is None


def test_only_the_calibrator_tuning_parameters_change_at_run_time():
    assert {spec.name for spec in specs_of('calibrator') if spec.runtime} == RUN_TIME
    for node in ('detector', 'driver_sim'):
        assert not any(spec.runtime for spec in specs_of(node))


def test_checks_name_the_parameter_and_the_accepted_range():
    from prs3_calibration.ros.parameters import integer, names, number, one_of, ParameterError

    with pytest.raises(ParameterError, match=r'^damping must be >= 0 N s/m, got -1\.0$'):
        number(0.0, unit='N s/m')('damping', -1.0)
    with pytest.raises(ParameterError, match=r"^damping must be a finite number .*'heavy'"):
        number(0.0, unit='N s/m')('damping', 'heavy')
    assert number(above=0.0)('rate', 40) == 40.0 and type(number()('x', 40)) is float
    with pytest.raises(ParameterError, match='^workers must be an integer from 0 to 4, got 9$'):
        integer(0, 4)('workers', 9)
    with pytest.raises(ParameterError, match='got 1.5'):
        integer(0)('seed', 1.5)
    assert integer(1)('n', 3.0) == 3
    with pytest.raises(ParameterError, match="^model must be one of '12', 'extended'"):
        one_of('12', 'extended', 'auto')('model', '13')
    # `-p model:=12` arrives as an integer; 13 and True are still refused.
    assert one_of('12', 'extended', 'auto')('model', 12) == '12'
    for value in (13, True, 12.0):
        with pytest.raises(ParameterError, match=f'^model must be one of .*got {value!r}$'):
            one_of('12', 'extended', 'auto')('model', value)
    assert names()('fixed', []) == [] and names()('fixed', None) == []
    with pytest.raises(ParameterError, match='distinct'):
        names()('fixed', ['d01', 'd01'])


def test_empty_array_of_another_type_becomes_the_declared_type():
    from prs3_calibration.ros.parameters import empty_arrays_as_declared
    from rclpy.parameter import Parameter

    pre_set = empty_arrays_as_declared(specs_of('calibrator'))
    # What `ros2 param set /calibrator fixed_parameters "[]"` sends: an empty bool array.
    changed = pre_set([Parameter('fixed_parameters', Parameter.Type.BOOL_ARRAY, []),
                       Parameter('noise_std', Parameter.Type.DOUBLE, 1e-6)])
    assert changed[0].type_ == Parameter.Type.STRING_ARRAY and changed[0].value == []
    assert changed[1].type_ == Parameter.Type.DOUBLE and changed[1].value == 1e-6


@pytest.fixture
def calibrator(ros_domain_id, tmp_path):
    """Yield a CalibratorNode in this process, in a context of its own."""
    import rclpy
    from rclpy.context import Context

    from prs3_calibration.ros.calibrator import CalibratorNode

    context = Context()
    rclpy.init(args=['calibrator', '--ros-args', '-p', f'dataset_file:={tmp_path / "d.jsonl"}',
                     '-p', f'output_file:={tmp_path / "c.yaml"}'], context=context,
               domain_id=ros_domain_id)
    node = CalibratorNode(context=context)
    try:
        yield node
    finally:
        node.destroy_node()
        context.try_shutdown()


def start_up_message(ros_domain_id, tmp_path, parameter, value):
    """Return the ParameterError message of a calibrator started with `parameter`:=`value`."""
    import rclpy
    from rclpy.context import Context

    from prs3_calibration.ros.calibrator import CalibratorNode
    from prs3_calibration.ros.parameters import ParameterError

    context = Context()
    rclpy.init(args=['calibrator', '--ros-args', '-p', f'dataset_file:={tmp_path / "e.jsonl"}',
                     '-p', f'{parameter}:={value}'], context=context, domain_id=ros_domain_id)
    try:
        with pytest.raises(ParameterError) as raised:
            CalibratorNode(context=context)
        return str(raised.value)
    finally:
        context.try_shutdown()


def test_fixed_parameters_is_a_string_array(calibrator):
    from rclpy.parameter import Parameter

    assert calibrator.describe_parameter('fixed_parameters').type == (
        Parameter.Type.STRING_ARRAY.value)
    assert calibrator.get_parameter('fixed_parameters').value == []


@pytest.mark.parametrize('parameter, value, yaml_value', [
    ('noise_std', -1.0, '-1.0'),
    ('fixed_parameters', ['d04'], '[d04]'),
    ('min_readings', 0, '0'),
    ('model', 'quadratic', 'quadratic'),
    ('reference_file', '/no/such/references.yaml', '/no/such/references.yaml'),
])
def test_a_bad_run_time_value_is_refused_as_at_start_up(calibrator, ros_domain_id, tmp_path,
                                                        parameter, value, yaml_value):
    from rclpy.parameter import Parameter

    before = calibrator.settings
    result, = calibrator.set_parameters([Parameter(parameter, value=value)])
    assert not result.successful
    assert result.reason == start_up_message(ros_domain_id, tmp_path, parameter, yaml_value)
    assert calibrator.settings is before and calibrator.get_parameter(parameter).value != value


def test_run_time_changes_take_effect(calibrator, tmp_path):
    from rclpy.parameter import Parameter

    references = tmp_path / 'references.yaml'
    references.write_text('priors:\n  d01: {value: 0.1, std: 1.0e-6}\n')
    results = calibrator.set_parameters([
        Parameter('noise_std', value=2e-6), Parameter('min_readings', value=30),
        Parameter('max_iterations', value=7), Parameter('reference_file', value=str(references)),
        Parameter('fixed_parameters', Parameter.Type.STRING_ARRAY, ['d02']),
        Parameter('model', value='auto')])
    assert all(result.successful for result in results), results
    settings = calibrator.settings
    assert (settings.noise_std, settings.max_iterations, settings.fixed) == (2e-6, 7, ('d02',))
    assert settings.priors == {'d01': (0.1, 1e-6)}
    assert calibrator.min_readings == 30 and calibrator.model == 'auto'
    # `ros2 param set /calibrator fixed_parameters "[]"` sends an empty bool array.
    result, = calibrator.set_parameters([
        Parameter('fixed_parameters', Parameter.Type.BOOL_ARRAY, [])])
    assert result.successful and calibrator.settings.fixed == ()


def test_changes_are_refused_while_a_calibration_runs(calibrator):
    from rclpy.parameter import Parameter

    from prs3_calibration.ros.calibrator import RUNNING_REFUSAL

    with calibrator._solve_lock:        # what a running calibration holds
        result, = calibrator.set_parameters([Parameter('min_readings', value=30)])
    assert not result.successful and result.reason == RUNNING_REFUSAL
    assert calibrator.min_readings == 12
    result, = calibrator.set_parameters([Parameter('min_readings', value=30)])
    assert result.successful and calibrator.min_readings == 30


def test_start_up_parameters_are_read_only(calibrator):
    from rclpy.parameter import Parameter

    result, = calibrator.set_parameters([Parameter('dataset_file', value='/tmp/other.jsonl')])
    assert not result.successful and 'read-only' in result.reason


def test_the_driver_shows_the_files_it_uses(ros_domain_id):
    import rclpy
    from rclpy.context import Context

    from prs3_calibration.ros.driver_sim import DriverSimNode
    from prs3_calibration.service.paths import config_file

    context = Context()
    rclpy.init(args=['driver_sim', '--ros-args', '-p', 'workers:=0'], context=context,
               domain_id=ros_domain_id)
    try:
        node = DriverSimNode(context=context)
        # What `ros2 param get /driver_sim plan_file` answers: the file in use, not ''.
        assert node.get_parameter('plan_file').value == str(config_file('demo_plan.yaml'))
        assert node.get_parameter('robot_file').value == node.settings.robot_file == str(
            config_file('simulated_robot.yaml'))
        node.close()
        node.destroy_node()
    finally:
        context.try_shutdown()
