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

"""Argument types of the ``prs3-calib`` command line: each parses one word or says why not."""

import argparse
import math


def finite_number(expected, accepted, accept):
    """
    Return an argparse type parsing a finite number for which ``accept(value)`` holds.

    `expected` names what the word should be ('a length in metres'), `accepted` the accepted
    range in the message ('> 0 s').
    """
    def parse(text):
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f'expected {expected}, got {text!r}') from None
        if not (math.isfinite(value) and accept(value)):
            raise argparse.ArgumentTypeError(f'must be {accepted}, got {text!r}')
        return value
    return parse


def positive_int(text):
    """Parse a whole number >= 1 (a count)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected an integer, got {text!r}') from None
    if value < 1:
        raise argparse.ArgumentTypeError(f'must be >= 1, got {value}')
    return value
