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

"""PNG plots of a calibration (matplotlib, Agg backend: no display needed)."""

from pathlib import Path

import numpy as np

JOINT_COLOURS = ('tab:blue', 'tab:orange', 'tab:green')


def _pyplot():
    import matplotlib

    matplotlib.use('Agg')
    from matplotlib import pyplot

    return pyplot


def plot_residuals(path, released, residuals, noise_std=None):
    """
    Write a bar chart of predicted - measured singular reading per reading (um) to `path`.

    `released` (N,) colours the bars by released joint; `noise_std` (m), the reading noise,
    draws +-1 sigma.
    """
    pyplot = _pyplot()
    released = np.asarray(released, dtype=int)
    microns = np.asarray(residuals, dtype=float) * 1e6
    figure, axes = pyplot.subplots(figsize=(8, 3.5))
    index = np.arange(microns.size)
    for joint in range(3):
        chosen = released == joint
        axes.bar(index[chosen], microns[chosen], color=JOINT_COLOURS[joint],
                 label=f'joint {joint} released')
    if noise_std:
        for sign in (-1, 1):
            axes.axhline(sign * noise_std * 1e6, color='grey', linestyle='--', linewidth=0.8)
    axes.axhline(0.0, color='black', linewidth=0.6)
    rms = float(np.sqrt(np.mean(microns ** 2))) if microns.size else 0.0
    axes.set(xlabel='reading', ylabel='predicted - measured (um)',
             title=f'Singular-reading residuals of the calibrated model (RMS {rms:.3g} um)')
    axes.legend(fontsize='small', ncol=3)
    return _save(pyplot, figure, path)


def plot_convergence(path, costs):
    """Write the readings' cost 0.5 sum(r^2) (m^2) per LM iteration (log scale) to `path`."""
    pyplot = _pyplot()
    figure, axes = pyplot.subplots(figsize=(6, 3.5))
    iterations = np.arange(1, len(costs) + 1)
    axes.semilogy(iterations, np.maximum(np.asarray(costs, dtype=float), 1e-300), 'o-')
    axes.set(xlabel='iteration', ylabel='cost 0.5 sum(r^2) (m^2)',
             title='Levenberg-Marquardt convergence')
    axes.grid(True, which='both', alpha=0.3)
    return _save(pyplot, figure, path)


def plot_pose_errors(path, labels, series):
    """
    Write platform position errors (um, log scale) per parameter set to `path`, grouped bars.

    `labels` name the parameter sets (e.g. nominal, each calibrated model); `series` is a
    list of (name, values m, one per label; None or NaN where there is none), e.g. RMS
    absolute and RMS gauge-aligned.
    """
    pyplot = _pyplot()
    figure, axes = pyplot.subplots(figsize=(7.5, 4.0))
    index = np.arange(len(labels))
    width = 0.8 / max(len(series), 1)
    for k, (name, values) in enumerate(series):
        microns = np.array([np.nan if v is None else v for v in values], dtype=float) * 1e6
        x = index - 0.4 + width * (k + 0.5)
        shown = np.isfinite(microns)
        axes.bar(x[shown], microns[shown], width, label=name)
        for xk, value in zip(x[shown], microns[shown]):
            axes.annotate(f'{value:.3g}', (xk, value), ha='center', va='bottom',
                          fontsize='small')
    axes.set_yscale('log')
    axes.set_xticks(index, labels)
    axes.set(ylabel='platform position error (um)',
             title='Pose error over the working space vs the true robot')
    axes.legend(fontsize='small')
    return _save(pyplot, figure, path)


def _save(pyplot, figure, path):
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    pyplot.close(figure)
    return Path(path)
