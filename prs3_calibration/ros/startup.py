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
Start-up of the package's nodes: malformed command-line arguments end with a message and exit 2.

``rclpy.init`` raises rcl's own error, with a C traceback of file positions, on a malformed
``--ros-args`` rule (``-p name`` without a value, ``-p name:=[1,``, a missing params file);
a typed parameter declaration raises rclpy's own exceptions on an override of the wrong type.
The nodes' ``main()`` s use :func:`init` and :data:`PARAMETER_ERRORS` so that each of these
is one line on stderr naming what is wrong, and exit status 2 (a usage error), as for a
parameter outside its range.
"""

import re
import sys

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.impl.implementation_singleton import rclpy_implementation

#: Exit status of a node stopped by a bad argument or parameter.
USAGE_EXIT = 2
#: rclpy's errors for a parameter override it cannot take (e.g. of the wrong type).
PARAMETER_ERRORS = (ParameterException,)
# rcl appends ", at /path/file.c:123" and "Error: ... at ..." details to its messages.
_RCL_DETAIL = re.compile(r'(\. Error:.*)?(, at \S+:\d+)+', re.DOTALL)


def rcl_message(error):
    """Return rcl's error text without its C source positions."""
    text = str(error).replace('failed to initialize rcl: ', '')
    return _RCL_DETAIL.sub('', text).strip().splitlines()[0].rstrip('.')


def init(node_name, args=None, **options):
    """
    Initialise rclpy with `args`; return True, or print why not and return False.

    `options` go to ``rclpy.init`` (e.g. ``signal_handler_options``). On False the caller
    returns :data:`USAGE_EXIT`.
    """
    try:
        rclpy.init(args=args, **options)
    except rclpy_implementation.RCLError as error:
        print(f'{node_name}: invalid ROS arguments: {rcl_message(error)}', file=sys.stderr)
        return False
    return True


def parameter_failure(node_name, error):
    """Print a parameter error of `node_name` and return :data:`USAGE_EXIT`."""
    print(f'{node_name}: invalid parameter: {error}', file=sys.stderr)
    return USAGE_EXIT
