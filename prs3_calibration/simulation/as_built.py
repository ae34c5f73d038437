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

"""Robots as built: a 12-parameter robot plus machining errors beyond the 12 parameters."""

from prs3_calibration.core.extended_model import EXTENDED_MODEL, ExtendedParameters


def as_built(params, rng, length_error, angle_error):
    """
    Return `params` (12-parameter or extended) with random errors beyond the 12 parameters.

    Per branch, uniform in +-`length_error` (m) on every coordinate of the rail point a_i and
    of the platform joint p_i, and in +-`angle_error` (rad) on the revolute axis' tilt and yaw:
    rail lines missing the common point, axes tilted and yawed, platform joints off the ideal
    circle. `rng` a numpy Generator.
    """
    vector = EXTENDED_MODEL.embed(params).as_vector()
    for i in (1, 2, 3):
        for name in ('tilt', 'yaw'):
            vector[EXTENDED_MODEL.parameter_index(f'{name}{i}')] += rng.uniform(
                -angle_error, angle_error)
        for point in ('a', 'p'):
            for axis in 'xyz':
                vector[EXTENDED_MODEL.parameter_index(f'{point}{i}_{axis}')] += rng.uniform(
                    -length_error, length_error)
    return ExtendedParameters.from_vector(vector)
