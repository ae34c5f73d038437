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
What a plan's singular readings can identify of a kinematic model (docs/design.md section 8).

The reading Jacobian (dq*/dk, weighted by each reading's effective noise) is column-scaled and
decomposed: its numerical rank counts the identifiable parameter combinations (at most the
number of distinct configurations); the model needs P minus its gauge (36 - 15 = 21 for the
extended model, 12 for the 12-parameter model). The weakest combinations of the parameters
left free by the gauge convention are named.
"""

from dataclasses import dataclass
import math

import numpy as np
from prs3_calibration.core.gauge import held_indices
from prs3_calibration.core.model_lookup import model_named
from prs3_calibration.core.singularity import solve_folds

#: Singular values below this fraction of the largest (column-scaled) count as zero: the
#: gauge directions sit at rounding level (~1e-16), identifiable ones above ~1e-6 on real plans.
RANK_TOLERANCE = 1e-9


class IdentifiabilityError(ValueError):
    """A plan cannot identify a model; the message says how far it falls short."""


def describe_combination(direction, names, count=4):
    """Return a readable 'c1 name1 + c2 name2 ...' for the largest entries of a unit vector."""
    order = np.argsort(-np.abs(direction))[:count]
    return ' '.join(f'{direction[i]:+.2f} {names[i]}' for i in order)


@dataclass(frozen=True)
class IdentifiabilityReport:
    """
    Identifiability of a model from a plan.

    `model` name; `releases` and `distinct_configurations` of the plan; `singular_values`
    (P,) of the column-scaled weighted Jacobian of all P parameters, largest first;
    `identifiable` its numerical rank; `required` P minus the gauge dimension; `free` the
    names the gauge convention leaves free; `condition_number` of their columns; `weakest`
    the weakest free combinations (readable, weakest first); `weakest_directions` (W, P).
    """

    model: str
    releases: int
    distinct_configurations: int
    singular_values: np.ndarray
    identifiable: int
    required: int
    free: tuple
    condition_number: float
    weakest: tuple
    weakest_directions: np.ndarray

    @property
    def ok(self):
        """Return True when the plan identifies every combination the model needs."""
        return self.identifiable >= self.required and math.isfinite(self.condition_number)

    def summary(self):
        """Return a one-paragraph text of the report."""
        return (f'{self.model} model: {self.identifiable} of {self.required} combinations '
                f'identifiable from {self.releases} releases ({self.distinct_configurations} '
                f'distinct configurations); condition number {self.condition_number:.3g}; '
                f'weakest: {self.weakest[0] if self.weakest else "-"}')


def _distinct(released, q_locked):
    keys = np.column_stack([released, np.round(q_locked, 9)])
    return int(np.unique(keys, axis=0).shape[0])


def identifiability(plan, params, model=None, noise_std=1e-6, weakest=3):
    """
    Return the :class:`IdentifiabilityReport` of `plan` for `model` at the robot `params`.

    `plan` a Plan (released, q_locked); `params` a robot of either model (embedded in `model`,
    default its own); `noise_std` the reading noise (m) that weights the rows (errors in
    variables, as in calibration). Raises NoSingularityError for releases without a fold.
    """
    model = params.model if model is None else model_named(model)
    robot = model.embed(params)
    folds = solve_folds(robot, plan.released, plan.q_locked)
    scale = noise_std * np.sqrt(1.0 + np.sum(folds.dq_dlocked ** 2, axis=1))
    jac = folds.dq_dk / scale[:, None]
    norms = np.linalg.norm(jac, axis=0)
    norms[norms == 0.0] = 1.0
    singular = np.linalg.svd(jac / norms, compute_uv=False)
    rank = int(np.count_nonzero(singular > RANK_TOLERANCE * singular[0]))
    held = held_indices(model)
    free = np.array([i for i in range(model.size) if i not in set(held.tolist())])
    _, free_singular, vt = np.linalg.svd(jac[:, free] / norms[free], full_matrices=False)
    condition = (float(free_singular[0] / free_singular[-1])
                 if free_singular[-1] > RANK_TOLERANCE * free_singular[0] else math.inf)
    directions = np.zeros((min(weakest, len(free)), model.size))
    for n in range(directions.shape[0]):
        directions[n, free] = vt[-1 - n] / norms[free]
        directions[n] /= np.linalg.norm(directions[n])
    names = model.parameter_names
    return IdentifiabilityReport(
        model=model.name, releases=int(len(plan.released)),
        distinct_configurations=_distinct(plan.released, plan.q_locked),
        singular_values=singular, identifiable=rank, required=model.size - len(held),
        free=tuple(names[i] for i in free), condition_number=condition,
        weakest=tuple(describe_combination(d, names) for d in directions),
        weakest_directions=directions)


def checked_identifiable(report):
    """Raise IdentifiabilityError unless `report` says the plan identifies its model."""
    if report.ok:
        return report
    raise IdentifiabilityError(
        f'the plan cannot identify the {report.model} model: {report.identifiable} of the '
        f'{report.required} parameter combinations it needs are determined by '
        f'{report.releases} releases ({report.distinct_configurations} distinct '
        f'configurations; at least {report.required} are needed); undetermined or weakest: '
        f'{report.weakest[0] if report.weakest else "-"}; use a plan with more distinct '
        'locked levels (e.g. config/extended_plan.yaml)')
