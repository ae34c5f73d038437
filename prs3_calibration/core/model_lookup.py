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
The kinematic models by name and by parameter-vector length (12 or 36).

Kept apart from ``models`` (the interface both models implement), which they import.
"""

import numpy as np
from prs3_calibration.core.extended_model import EXTENDED_MODEL
from prs3_calibration.core.model import TWELVE_PARAMETER_MODEL
from prs3_calibration.core.models import KinematicModel


def model_named(name):
    """Return the model called `name` ('12' or 'extended'); ValueError lists the accepted."""
    known = {TWELVE_PARAMETER_MODEL.name: TWELVE_PARAMETER_MODEL,
             EXTENDED_MODEL.name: EXTENDED_MODEL}
    if isinstance(name, KinematicModel):
        return name
    try:
        return known[str(name)]
    except KeyError:
        raise ValueError(f'unknown kinematic model {name!r}; accepted: '
                         f'{", ".join(repr(k) for k in known)}') from None


def model_of_vector(vector):
    """Return the model whose parameter vectors have the length of `vector` (12 or 36)."""
    for model in (TWELVE_PARAMETER_MODEL, EXTENDED_MODEL):
        if np.shape(vector) == (model.size,):
            return model
    raise ValueError(f'no kinematic model has {np.shape(vector)} parameters; accepted: 12 '
                     '(model 12), 36 (model extended)')
