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
Node parameters declared from one declarative spec per node, read and checked in one place.

A node lists its parameters as :class:`ParameterSpec` entries (name, default, description with
unit and accepted range, check, whether it may change at run time); :func:`declare_parameters`
declares them all and returns the checked values, raising :class:`ParameterError` naming the
parameter and its accepted range; :func:`set_parameters_callback` checks run-time changes
(``ros2 param set``) with the same checks, so a change is refused with the message a bad
start-up value gets. Parameters that may not change at run time are declared read-only.
"""

from dataclasses import dataclass
import math
from typing import Any, Callable, Optional

from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.parameter import Parameter


class ParameterError(ValueError):
    """A node parameter has a value outside its accepted range (the message names both)."""


def _accept(name, value):
    return value


@dataclass(frozen=True)
class ParameterSpec:
    """
    One node parameter.

    `default` is the value, or a callable returning it when the node starts (a default that
    depends on the environment, e.g. an installed file: config files leave it commented out).
    `check(name, value)` returns the value converted (e.g. an integer given for a float), or
    raises ParameterError. `static_type`: a rclpy Parameter.Type the value must have; None
    (the default) declares the parameter dynamically typed, so that a wrongly typed value (an
    integer for a number, a word for a number) reaches `check` and gets its message. `runtime`:
    settable with ``ros2 param set`` while the node runs (otherwise read-only).
    """

    name: str
    default: Any
    description: str
    check: Callable[[str, Any], Any] = _accept
    runtime: bool = False
    static_type: Optional[Parameter.Type] = None

    @property
    def environment_default(self):
        """Return whether the default is computed when the node starts."""
        return callable(self.default)

    def default_value(self):
        """Return the default value (computed now if it depends on the environment)."""
        return self.default() if callable(self.default) else self.default

    def checked(self, value):
        """Return `value` checked and converted, or raise ParameterError."""
        return self.check(self.name, value)

    def descriptor(self):
        """Return the rcl ParameterDescriptor of this parameter."""
        descriptor = ParameterDescriptor(
            description=self.description, read_only=not self.runtime,
            dynamic_typing=self.static_type is None)
        return descriptor


def declare_parameters(node, specs):
    """
    Declare every spec on `node`; return {name: checked value}, or raise ParameterError.

    A malformed override (a type rclpy refuses) is reported as a ParameterError naming it.
    """
    values = {}
    for spec in specs:
        default = spec.default_value()
        try:
            if spec.static_type is not None and default == [] and spec.runtime:
                # rclpy types an empty list as a byte array: declare the type, then the value.
                parameter = node.declare_parameter(spec.name, spec.static_type,
                                                   spec.descriptor())
                if parameter.type_ == Parameter.Type.NOT_SET:
                    node.set_parameters([Parameter(spec.name, spec.static_type, [])])
                    parameter = node.get_parameter(spec.name)
            else:
                parameter = node.declare_parameter(spec.name, default, spec.descriptor())
        except ParameterError:
            raise
        except Exception as error:   # rclpy's own exceptions for malformed overrides
            raise ParameterError(f'{spec.name}: {error}') from None
        values[spec.name] = spec.checked(parameter.value)
    return values


_ARRAY_TYPES = (Parameter.Type.BYTE_ARRAY, Parameter.Type.BOOL_ARRAY,
                Parameter.Type.INTEGER_ARRAY, Parameter.Type.DOUBLE_ARRAY,
                Parameter.Type.STRING_ARRAY)


def accept_run_time_changes(node, specs, apply, busy=None):
    """
    Let `node` take run-time changes of its `runtime` specs (``ros2 param set``).

    Each change is checked by its spec, then given to `apply` (see
    :func:`set_parameters_callback`). An empty array of any type sets an empty array
    parameter: ``ros2 param set NODE NAME "[]"`` sends a bool array, which a string array
    parameter would refuse.
    """
    node.add_pre_set_parameters_callback(empty_arrays_as_declared(specs))
    node.add_on_set_parameters_callback(set_parameters_callback(specs, apply, busy))


def empty_arrays_as_declared(specs):
    """Return a pre-set callback that gives an empty array its parameter's declared type."""
    array_types = {spec.name: spec.static_type for spec in specs
                   if spec.runtime and spec.static_type in _ARRAY_TYPES}

    def pre_set(parameters):
        return [Parameter(p.name, array_types[p.name], [])
                if p.name in array_types and p.type_ in _ARRAY_TYPES and len(p.value) == 0
                else p for p in parameters]

    return pre_set


def set_parameters_callback(specs, apply, busy=None):
    """
    Return an on-set-parameters callback that checks run-time changes against `specs`.

    `apply(changes)` gets {name: checked value} of the changed parameters; it may raise
    ParameterError (e.g. for a combination that does not hold), which refuses the change with
    that message. `busy()`, if given, returns a reason to refuse every change now (e.g. a
    calibration is running), or '' to allow it.
    """
    by_name = {spec.name: spec for spec in specs}

    def on_set(parameters):
        changes = {}
        try:
            for parameter in parameters:
                spec = by_name.get(parameter.name)
                if spec is None or not spec.runtime:
                    continue   # read-only or not ours: rclpy's own checks apply
                changes[spec.name] = spec.checked(parameter.value)
            if changes:
                reason = busy() if busy is not None else ''
                if reason:
                    return SetParametersResult(successful=False, reason=reason)
                apply(changes)
        except ParameterError as error:
            return SetParametersResult(successful=False, reason=str(error))
        return SetParametersResult(successful=True)

    return on_set


# -- checks: each returns a check(name, value) for ParameterSpec --------------------------------

def _is_number(value):
    return not isinstance(value, bool) and isinstance(value, (int, float))


def number(minimum=None, maximum=None, above=None, unit=''):
    """
    Return a check of a finite float: >= `minimum`, > `above`, <= `maximum`.

    Bounds that are None are not checked.

    `unit` is named in the message (e.g. 'm', 'N s/m').
    """
    bounds = ([f'>= {minimum:g}'] if minimum is not None else []) + (
        [f'> {above:g}'] if above is not None else []) + (
        [f'<= {maximum:g}'] if maximum is not None else [])
    wanted = ' and '.join(bounds) or 'finite'
    suffix = f' {unit}' if unit else ''

    def checked(name, value):
        if not _is_number(value) or not math.isfinite(value):
            raise ParameterError(f'{name} must be a finite number ({wanted}{suffix}), got '
                                 f'{value!r}')
        if ((minimum is not None and value < minimum) or (above is not None and value <= above)
                or (maximum is not None and value > maximum)):
            raise ParameterError(f'{name} must be {wanted}{suffix}, got {value!r}')
        return float(value)
    return checked


def integer(minimum=None, maximum=None, note=''):
    """Return a check of a whole number in [minimum, maximum] (a whole float is accepted)."""
    if minimum is not None and maximum is not None:
        wanted = f'an integer from {minimum} to {maximum}'
    elif minimum is not None:
        wanted = f'an integer >= {minimum}'
    else:
        wanted = 'an integer'
    wanted += note

    def checked(name, value):
        if (not _is_number(value) or not math.isfinite(value) or value != int(value)
                or (minimum is not None and value < minimum)
                or (maximum is not None and value > maximum)):
            raise ParameterError(f'{name} must be {wanted}, got {value!r}')
        return int(value)
    return checked


def boolean():
    """Check true or false."""
    def checked(name, value):
        if not isinstance(value, bool):
            raise ParameterError(f'{name} must be true or false, got {value!r}')
        return value
    return checked


def text(nonempty=False, what='a string'):
    """Check a string (non-empty if `nonempty`); `what` names it in the message."""
    def checked(name, value):
        if not isinstance(value, str) or (nonempty and not value):
            raise ParameterError(f'{name} must be {what}, got {value!r}')
        return value
    return checked


def one_of(*choices):
    """
    Check one of the strings `choices`.

    An integer whose digits are a choice is that choice: ``-p model:=12`` and
    ``ros2 param set ... model 12`` reach the node as the integer 12 (YAML typing).
    """
    def checked(name, value):
        if (isinstance(value, int) and not isinstance(value, bool)
                and str(value) in choices):
            return str(value)
        if value not in choices or not isinstance(value, str):
            raise ParameterError(f'{name} must be one of {", ".join(map(repr, choices))}, got '
                                 f'{value!r}')
        return value
    return checked


def names(count=None, what='names'):
    """
    Check a list of distinct non-empty strings (exactly `count` of them if given).

    Any empty array counts as the empty list (``ros2 param set ... "[]"`` sends a bool array).
    """
    wanted = f'{count} distinct non-empty {what}' if count else f'a list of distinct {what}'

    def checked(name, value):
        if value is None or (isinstance(value, (list, tuple)) and len(value) == 0):
            value = []   # `name: []` in a parameter file is read as not set
        if (not isinstance(value, (list, tuple)) or (count is not None and len(value) != count)
                or not all(isinstance(v, str) and v for v in value)
                or len(set(value)) != len(value)):
            raise ParameterError(f'{name} must be {wanted}, got {value!r}')
        return list(value)
    return checked


def numbers(count, what='numbers'):
    """Check a list of `count` finite numbers; return them as floats."""
    def checked(name, value):
        if (not isinstance(value, (list, tuple)) or len(value) != count
                or not all(_is_number(v) and math.isfinite(v) for v in value)):
            raise ParameterError(f'{name} must be {count} finite {what}, got {value!r}')
        return [float(v) for v in value]
    return checked
