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
The physical robot for the simulation: one release under gravity, and the encoder model.

A release (docs/design.md section 5): two joints locked, the third released; gravity pivots the
platform down, the released joint extends to its fold (the singular reading), then retracts.

Mechanics. With two joints locked the loop has one degree of freedom: a smooth curve in the
scaled coordinates ``y = (lam_0, lam_1, lam_2, q_i / L)`` (rad, ``L`` the mean leg length)
on which ``f(y) = 0``. ``q_i`` is no coordinate for it (``dq_i/ds = 0`` at the fold), so the
motion is parametrised by ``sigma = c . (y - y_start)``, ``c`` the unit chord of the traced
curve; ``sigma`` stays regular through the fold (``c . dy/ds`` is checked > 0.2 all along).

Mass model: the platform is a rigid body of mass ``platform_mass`` carried as three equal
point masses at the spherical-joint centres (so it has rotational inertia, that of the
vertex masses); the legs are massless; the released slider has mass ``slider_mass`` on its
rail; the locked sliders do not move. Lagrangian in ``sigma``::

    T = 1/2 M(sigma) sigma_dot^2,  M = (m / 3) sum_i |da_i/dsigma|^2 + m_s (dq_i/dsigma)^2
    V = g (m z_c + m_s sin(gamma_i) q_i),   z_c the height of the joints' centroid
    M sigma_ddot + 1/2 M' sigma_dot^2 + V' = -c_v (dq_i/dsigma)^2 sigma_dot
                                             - F_c |dq_i/dsigma| sign(sigma_dot)

with viscous damping ``c_v`` (N s/m) and Coulomb friction ``F_c`` (N) on the released slider.
Defaults (:class:`ReleasePhysics`): 5 kg platform, 0.1 kg slider, 40 N s/m, no friction.

Numerics. The curve is traced by pseudo-arclength continuation (nodes every ``trace_step``),
then ``y``, ``q_i``, ``M`` and ``V`` are fitted as Chebyshev series in ``sigma`` to exact values
at Chebyshev-Lobatto points (each projected onto ``f = 0``; tangent and curvature analytic),
the degree doubling until the series' tail is below 1e-11 of its size. ``M'``, ``V'`` and
``dq_i/dsigma`` are the series' derivatives, so the integrated system is itself Lagrangian and
its energy balance holds to the integrator's tolerance. ``scipy.integrate.solve_ivp`` (DOP853,
rtol INTEGRATION_RTOL, dense output) integrates from rest, with events for the fold (its time),
the end and a stall. The fold is found on the series and polished by Newton on the exact
curve; every reported sample is projected exactly onto ``f = 0`` at its ``sigma`` (Newton on
``{f = 0, c . y = sigma}``), so the closure residual stays at rounding level (no drift) and the
released joint's maximum is the exact fold of the closure equations.

Between releases, :func:`~prs3_calibration.simulation.plan_run.commanded_move` drives all
joints to the next start, and :func:`~prs3_calibration.simulation.plan_run.simulate_plan`
strings moves and releases into one stream.

Outcomes (:class:`ReleaseOutcome`): ``passed_fold`` (the fold was passed; the release ends once
the joint has retracted by ``retract_margin``), ``stalled`` (the motion stops or reverses before
the fold, static friction holds it at the start, or ``max_duration`` runs out), ``hit_limit``
(the released joint reaches ``joint_limits`` before the fold). The joint then locks again.
"""

from dataclasses import dataclass, field, fields, replace
import enum
import math

import numpy as np
from numpy.polynomial import chebyshev
from prs3_calibration.core.kinematics import (
    forward_kinematics, geometry, KinematicsError, loop_terms, PAIR_SIGNS)
from prs3_calibration.core.readings import checked_release, LOCKED_JOINTS
from prs3_calibration.core.threads import one_blas_thread
from scipy.fft import dct
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicHermiteSpline
from scipy.optimize import brentq

_MINOR_COLUMNS = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]])
_MINOR_SIGNS = np.array([1.0, -1.0, 1.0, -1.0])
#: Smallest c . (unit tangent) accepted for the curve parameter sigma (regularity margin).
MIN_PARAMETER_ALIGNMENT = 0.2
#: Closure residual (m^2) every reported sample must meet.
SAMPLE_RESIDUAL_TOLERANCE = 1e-12
#: Relative tolerance of the time integration (energy balance and timing hold to about it).
INTEGRATION_RTOL = 1e-7
#: Most right-hand-side evaluations of one release's integration (~30 s of CPU here). Heavy
#: damping or a light platform make the motion stiff, and the explicit integrator's work grows
#: with the damping rate c_v q'^2 / M (nominal robot: ~40 000 at 1000 N s/m); past this
#: budget the release is a SimulationError instead of an unbounded computation.
MAX_INTEGRATION_EVALUATIONS = 150_000


class ReleaseOutcome(str, enum.Enum):
    """How a release ended (the values are the strings the node announces)."""

    PASSED_FOLD = 'passed_fold'
    STALLED = 'stalled'
    HIT_LIMIT = 'hit_limit'


class SimulationError(KinematicsError):
    """The release cannot be simulated (start does not assemble, curve not traceable)."""


@dataclass(frozen=True)
class ReleasePhysics:
    """
    Physical constants of the simulated robot and the release procedure.

    platform_mass: kg (> 0), carried at the three spherical joints (see module docstring).
    slider_mass: kg (>= 0), the released slider. damping: viscous damping of the released
    slider, N s/m (>= 0). coulomb_friction: N (>= 0). gravity: m/s^2 (> 0).
    hold_before / hold_after: seconds at rest before the release and after the joint locks
    again (>= 0). retract_margin: m (> 0), how far the joint retracts past the fold before it
    locks. joint_limits: (lower, upper) released-joint readings (m). max_duration: s (> 0),
    longest motion before the release counts as stalled. trace_step: node spacing of the
    traced curve in scaled coordinates (rad, and metres / mean leg length), in (0, 0.1].

    Defaults: 5 kg platform, 0.1 kg slider, 40 N s/m damping, no Coulomb friction, 1 mm
    retraction, 50 ms holds. Nominal robot, locks (0.25, 0.25) m: the joint rises 63.9 mm to
    the fold 0.37 s after release, at up to 0.26 m/s on the way (undamped: 0.13 s, 0.75 m/s);
    over the locked band 0.22-0.31 m the fold comes 0.15-0.9 s after release. The driving
    force along the released rail at the start is only a few N (the level start is nearly
    a rest point): a heavy slider (>~0.5 kg for a 5 kg platform) stalls releases low in the
    band, which is why the default slider is light.
    """

    platform_mass: float = 5.0
    slider_mass: float = 0.1
    damping: float = 40.0
    coulomb_friction: float = 0.0
    gravity: float = 9.81
    hold_before: float = 0.05
    hold_after: float = 0.05
    retract_margin: float = 1e-3
    joint_limits: tuple = (0.0, 0.5)
    max_duration: float = 10.0
    trace_step: float = 0.04

    def __post_init__(self):
        def number(name, low, low_open, high=math.inf):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating,
                                                                 np.integer)):
                raise ValueError(f'{name} must be a number, got {value!r}')
            value = float(value)
            ok = math.isfinite(value) and (value > low if low_open else value >= low)
            if not ok or value > high:
                bound = '>' if low_open else '>='
                raise ValueError(f'{name} must be finite, {bound} {low}'
                                 + (f' and <= {high}' if math.isfinite(high) else '')
                                 + f', got {value!r}')
            object.__setattr__(self, name, value)

        number('platform_mass', 0.0, True)
        number('slider_mass', 0.0, False)
        number('damping', 0.0, False)
        number('coulomb_friction', 0.0, False)
        number('gravity', 0.0, True)
        number('hold_before', 0.0, False)
        number('hold_after', 0.0, False)
        number('retract_margin', 0.0, True)
        number('max_duration', 0.0, True)
        number('trace_step', 0.0, True, 0.1)
        try:
            lower, upper = (float(v) for v in self.joint_limits)
        except (TypeError, ValueError):
            raise ValueError(f'joint_limits must be (lower, upper) readings in m, '
                             f'got {self.joint_limits!r}') from None
        if not (math.isfinite(lower) and math.isfinite(upper) and lower < upper):
            raise ValueError(f'joint_limits must be finite with lower < upper (m), '
                             f'got {self.joint_limits!r}')
        object.__setattr__(self, 'joint_limits', (lower, upper))

    @classmethod
    def from_options(cls, options):
        """Build from keyword options; unknown names raise ValueError listing the accepted."""
        accepted = [f.name for f in fields(cls)]
        unknown = sorted(set(options) - set(accepted))
        if unknown:
            raise ValueError(f'unknown physics option(s) {", ".join(unknown)}; accepted: '
                             f'{", ".join(accepted)}')
        return cls(**options)


def encoder_readings(q_true, resolution=0.0, noise_std=0.0, rng=None):
    """
    Return what the encoders report for true readings `q_true` (m), any shape.

    Gaussian noise of `noise_std` (m) is added, then the value is quantised to multiples of
    `resolution` (m; 0 = none). `rng` is a numpy Generator (needed when noise_std > 0).
    """
    resolution, noise_std = checked_encoder(resolution, noise_std)
    q = np.array(q_true, dtype=float)
    if noise_std > 0.0:
        if rng is None:
            raise ValueError('encoder noise needs a random generator (rng)')
        q = q + rng.normal(0.0, noise_std, size=q.shape)
    if resolution > 0.0:
        q = resolution * np.round(q / resolution)
    return q


def checked_encoder(resolution, noise_std):
    for name, value in (('encoder_resolution', resolution), ('encoder_noise_std', noise_std)):
        if isinstance(value, bool) or not (isinstance(value, (int, float, np.floating))
                                           and math.isfinite(value) and value >= 0.0):
            raise ValueError(f'{name} must be a finite number >= 0 (m), got {value!r}')
    return float(resolution), float(noise_std)


def checked_rate(rate_hz):
    if isinstance(rate_hz, bool) or not (isinstance(rate_hz, (int, float, np.floating))
                                         and math.isfinite(rate_hz) and rate_hz > 0.0):
        raise ValueError(f'rate_hz must be a finite number > 0 (Hz), got {rate_hz!r}')
    return float(rate_hz)


@dataclass(frozen=True)
class ReleaseResult:
    """
    One simulated release, sampled at the encoder rate.

    Times `t` (N,) s from the start of the hold before the release (the release happens at
    `release_time`); `q` (N, 3) encoder readings as reported (noise, quantisation), `q_true`
    (N, 3) the noiseless readings, `velocity` (N, 3) joint velocities (m/s), `lam` (N, 3) leg
    angles (rad), `height` (N,) platform centre-of-mass height (m), `residual` (N,) closure
    residual max |f| (m^2); energies (N,) in J: `kinetic_energy`, `potential_energy` (relative
    to the start), `dissipated_energy` (damping and friction work so far).
    `outcome` a ReleaseOutcome and `reason` a sentence; `true_peak` the released joint's
    maximum (m, the fold) and `peak_time` (s) when the fold was passed, else None;
    `end_time` when the joint locked again (s); `driving_force` the gravity force along the
    released rail at the start (N, what static friction must exceed to hold it).
    """

    released: int
    q_locked: np.ndarray
    start: float
    rate_hz: float
    t: np.ndarray
    q: np.ndarray
    q_true: np.ndarray
    velocity: np.ndarray
    lam: np.ndarray
    height: np.ndarray
    residual: np.ndarray
    kinetic_energy: np.ndarray
    potential_energy: np.ndarray
    dissipated_energy: np.ndarray
    outcome: ReleaseOutcome
    reason: str
    true_peak: object
    peak_time: object
    release_time: float
    end_time: float
    driving_force: float
    encoder_resolution: float = 0.0
    encoder_noise_std: float = 0.0
    physics: ReleasePhysics = field(default_factory=ReleasePhysics)

    @property
    def q_released(self):
        """Return the reported readings of the released joint (m), shape (N,)."""
        return self.q[:, self.released]

    def with_encoder(self, encoder_resolution=0.0, encoder_noise_std=0.0, seed=None):
        """Return a copy with a new encoder draw over the same noiseless motion."""
        rng = np.random.default_rng(seed)
        q = encoder_readings(self.q_true, encoder_resolution, encoder_noise_std, rng)
        return replace(self, q=q, encoder_resolution=float(encoder_resolution),
                       encoder_noise_std=float(encoder_noise_std))


class _ReleaseCurve:
    """The closed-loop curve of one release in scaled coordinates y = (lam, q_i / scale)."""

    def __init__(self, robot, released, q_locked):
        self.robot = robot
        self.geom = geometry(robot)
        self.released = released
        self.locked = LOCKED_JOINTS[released]
        self.q_locked = q_locked
        self.scale = float(np.mean(self.geom.leg_length))
        self.rail = self.geom.rail[released]
        self.direction = None   # c, the unit parameter direction, set by set_direction()
        self.origin = None

    def readings(self, y):
        """Return the encoder triples (..., 3) (m) of curve points y (..., 4)."""
        q = np.empty(y.shape[:-1] + (3,))
        q[..., self.locked[0]] = self.q_locked[0]
        q[..., self.locked[1]] = self.q_locked[1]
        q[..., self.released] = y[..., 3] * self.scale
        return q

    def evaluate(self, y):
        """Return (loop terms, df/dy (..., 3, 4)) at y."""
        terms = loop_terms(self.robot, y[..., :3], self.readings(y), self.geom)
        jac = np.concatenate(
            [terms.jac_lam, terms.jac_q[..., :, self.released, None] * self.scale], axis=-1)
        return terms, jac

    @staticmethod
    def null_vector(jac):
        """Return the unit null vector (..., 4) of 3x4 matrices (signed 3x3 minors)."""
        minors = np.linalg.det(np.moveaxis(jac[..., :, _MINOR_COLUMNS], -2, -3))
        t = minors * _MINOR_SIGNS
        return t / np.linalg.norm(t, axis=-1, keepdims=True)

    def newton(self, y, row, target, f_tolerance=1e-15, max_iter=10):
        """
        Newton onto {f = 0, row . y = target} from y (..., 4); return (y, converged (...)).

        Converged points have max |f| <= f_tolerance (m^2) and |row . y - target| <= 1e-14.
        """
        y = np.array(y, dtype=float)
        row = np.broadcast_to(row, y.shape)
        for _ in range(max_iter):
            terms, jac = self.evaluate(y)
            offset = np.einsum('...x,...x->...', row, y) - target
            converged = ((np.max(np.abs(terms.f), axis=-1) <= f_tolerance)
                         & (np.abs(offset) <= 1e-14))
            if np.all(converged):
                break
            system = np.concatenate([jac, row[..., None, :]], axis=-2)
            value = np.concatenate([terms.f, offset[..., None]], axis=-1)
            y -= np.linalg.solve(system, value[..., None])[..., 0]
        return y, converged

    def set_direction(self, origin, direction):
        """Fix sigma = direction . (y - origin)."""
        self.origin = origin
        self.direction = direction

    def sigma(self, y):
        """Return the curve parameter sigma of points y (..., 4)."""
        return (y - self.origin) @ self.direction

    def project(self, sigma, guess):
        """Return the curve points y (N, 4) at parameters sigma (N,), Newton from `guess`."""
        y, converged = self.newton(guess, self.direction, sigma + self.origin @ self.direction)
        if not np.all(converged):
            raise SimulationError(f'{np.count_nonzero(~converged)} point(s) of the release '
                                  'curve did not converge onto f = 0')
        return y

    def derivatives(self, y):
        """
        Return the motion data of points y (N, 4) on the curve (see the keys below).

        `yp`, `ypp`: dy/dsigma, d2y/dsigma2 (N, 4); `w`, `acc`: da_i/dsigma and d2a_i/dsigma2
        (N, 3, 3) of the spherical joints (m); `terms` the loop terms; `alignment` c . t.
        """
        terms, jac = self.evaluate(y)
        t = self.null_vector(jac)
        alignment = t @ self.direction
        # Orient along c: valid where the curve is known to be regular (c . t > 0 at the
        # traced nodes, checked by simulate_release).
        t = t * np.sign(alignment)[..., None]
        alignment = np.abs(alignment)
        yp = t / alignment[..., None]
        leg = terms.leg_dir
        second = terms.leg_second   # d^2 S_i / dlam_i^2, for either kinematic model
        w = leg * yp[..., :3, None]
        w[..., self.released, :] += self.rail * (self.scale * yp[..., 3, None])
        de = np.einsum('km,...mx->...kx', PAIR_SIGNS, w)
        e2 = np.einsum('km,...mx->...kx', PAIR_SIGNS, second * (yp[..., :3, None] ** 2))
        f_yy = 2.0 * np.einsum('...kx,...kx->...k', de, de) + 2.0 * np.einsum(
            '...kx,...kx->...k', terms.pair_vec, e2)
        system = np.concatenate(
            [jac, np.broadcast_to(self.direction, jac.shape[:-2] + (1, 4))], axis=-2)
        rhs = np.concatenate([-f_yy, np.zeros(f_yy.shape[:-1] + (1,))], axis=-1)
        ypp = np.linalg.solve(system, rhs[..., None])[..., 0]
        acc = second * (yp[..., :3, None] ** 2) + leg * ypp[..., :3, None]
        acc[..., self.released, :] += self.rail * (self.scale * ypp[..., 3, None])
        return {'terms': terms, 'tangent': t, 'alignment': alignment, 'yp': yp, 'ypp': ypp,
                'w': w, 'acc': acc}


def _mechanics(curve, physics, data):
    """Return M, M', V, V', V'', q', q'' (each (N,)) from curve derivative `data`."""
    m, m_s, g = physics.platform_mass, physics.slider_mass, physics.gravity
    scale, sin_gamma = curve.scale, curve.rail[2]   # the rail's rise per unit of travel
    w, acc, yp, ypp = data['w'], data['acc'], data['yp'], data['ypp']
    qp, qpp = scale * yp[..., 3], scale * ypp[..., 3]
    mass = m / 3.0 * np.einsum('...mx,...mx->...', w, w) + m_s * qp ** 2
    mass_p = 2.0 * m / 3.0 * np.einsum('...mx,...mx->...', w, acc) + 2.0 * m_s * qp * qpp
    height = data['terms'].joints[..., 2].mean(axis=-1)
    potential = g * (m * height + m_s * sin_gamma * data['terms'].d[..., curve.released])
    potential_p = g * (m * w[..., 2].mean(axis=-1) + m_s * sin_gamma * qp)
    potential_pp = g * (m * acc[..., 2].mean(axis=-1) + m_s * sin_gamma * qpp)
    return mass, mass_p, potential, potential_p, potential_pp, qp, qpp


def _trace(curve, y0, physics, max_nodes=2000):
    """
    Trace the curve from y0 until past the fold by the retract margin or out of limits.

    Pseudo-arclength continuation with unit tangent steps; returns the nodes (K, 4) and their
    unit tangents (K, 4), oriented continuously from the extending direction at y0.
    """
    scale = curve.scale
    lower, upper = physics.joint_limits
    _, jac = curve.evaluate(y0)
    t = curve.null_vector(jac)
    t = t if t[3] >= 0.0 else -t
    # Which way along the curve the joint extends is known only up to that sign: a start at
    # the fold itself (t[3] = 0) has no extending direction.
    if t[3] < 1e-9:
        raise SimulationError('the released joint cannot extend from the release start '
                              '(it is at its fold)')
    nodes, tangents = [y0.copy()], [t]
    y, h, q_max, passed = y0.copy(), physics.trace_step, y0[3] * scale, False
    while len(nodes) < max_nodes:
        predicted = y + h * t
        # Nodes only guide the exact series fit: 1e-12 m^2 is close enough.
        y_new, ok = curve.newton(predicted, t, t @ predicted, f_tolerance=1e-12)
        if not ok or np.linalg.norm(y_new - predicted) > 0.5 * h:
            h /= 2.0
            if h < 1e-7:
                raise SimulationError('the release curve could not be traced (step below 1e-7)')
            continue
        _, jac = curve.evaluate(y_new)
        t_new = curve.null_vector(jac)
        t_new = t_new if t_new @ t > 0.0 else -t_new
        nodes.append(y_new)
        tangents.append(t_new)
        q = y_new[3] * scale
        passed |= t_new[3] <= 0.0
        q_max = max(q_max, q)
        if q > upper or q < lower or (passed and q < q_max - physics.retract_margin):
            return np.array(nodes), np.array(tangents)
        if not np.all(np.abs(y_new[:3]) < np.pi):
            raise SimulationError('the release curve leaves the range of leg angles')
        y, t = y_new, t_new
        h = min(physics.trace_step, 1.5 * h)
    raise SimulationError(f'the release curve did not pass its fold within {max_nodes} nodes')


class _CurveSeries:
    """
    Chebyshev series in sigma over [0, length] of the curve and its mechanics.

    Fitted to exact values at Chebyshev-Lobatto points (projected onto the curve); the degree
    grows until the last coefficients fall below SERIES_TOLERANCE of the largest. Holds y
    (4 columns) and q, M, V; the ODE uses M, dM/dsigma, dV/dsigma and dq/dsigma, the last three
    differentiated from the fitted series so that the interpolated system stays Lagrangian.
    """

    DEGREES = (32, 64, 128, 256)     # nested Chebyshev-Lobatto grids
    SERIES_TOLERANCE = 1e-11

    def __init__(self, curve, physics, length, guess):
        self.length = length
        values = None
        for degree in self.DEGREES:
            x = np.cos(np.pi * np.arange(degree + 1) / degree)
            new = slice(None) if values is None else slice(1, None, 2)
            sigma = self.sigma_of(x[new])
            y = curve.project(sigma, guess(sigma))
            mass, _, potential, *_ = _mechanics(curve, physics, curve.derivatives(y))
            fresh = np.column_stack([y, y[:, 3] * curve.scale, mass, potential])
            if values is not None:     # the previous grid is every other point of this one
                fresh = np.insert(fresh, np.arange(values.shape[0] - 1), values[:-1], axis=0)
                fresh = np.vstack([fresh, values[-1]])
            values = fresh
            coefficients = dct(values, type=1, axis=0) / degree
            coefficients[[0, -1]] /= 2.0
            size = np.max(np.abs(coefficients), axis=0)
            tail = np.max(np.abs(coefficients[-3:]), axis=0)
            if np.all(tail <= self.SERIES_TOLERANCE * size):
                break
            self.y, self.length = coefficients[:, :4], length

            def guess(sigma, series=self):
                return series.evaluate(series.y, sigma)
        else:
            raise SimulationError('the release curve is not smooth enough for its series '
                                  f'(tail {np.max(tail / size):.2g} at degree {degree})')
        self.y = coefficients[:, :4]
        self.q = coefficients[:, 4]
        d_dsigma = 2.0 / length
        derivative = chebyshev.chebder(coefficients[:, 4:], axis=0) * d_dsigma
        self.q_slope = derivative[:, 0]
        # Columns M, dM/dsigma, dV/dsigma, dq/dsigma, padded to one length for the ODE.
        rhs = np.zeros((degree + 1, 4))
        rhs[:, 0] = coefficients[:, 5]
        rhs[:-1, 1] = derivative[:, 1]
        rhs[:-1, 2] = derivative[:, 2]
        rhs[:-1, 3] = derivative[:, 0]
        self.rhs_coefficients = rhs
        self.potential = coefficients[:, 6]
        self.degree = degree
        self._k = np.arange(degree + 1)

    def x_of(self, sigma):
        """Return the series variable x in [-1, 1] of sigma."""
        return 2.0 * np.asarray(sigma) / self.length - 1.0

    def sigma_of(self, x):
        """Return sigma of the series variable x."""
        return 0.5 * (np.asarray(x) + 1.0) * self.length

    def mechanics(self, sigma):
        """Return (M, dM/dsigma, dV/dsigma, dq/dsigma) at one sigma (the ODE's hot path)."""
        # Trial stages of the integrator may probe beyond the traced interval, which the
        # motion itself never leaves (it stops at sigma_stop < length): hold the end values.
        x = min(max(2.0 * sigma / self.length - 1.0, -1.0), 1.0)
        return (np.cos(self._k * math.acos(x)) @ self.rhs_coefficients).tolist()

    def evaluate(self, coefficients, sigma):
        """Return a fitted series at sigma (any shape; trailing columns for 2-D series)."""
        values = chebyshev.chebval(self.x_of(sigma), coefficients)
        return np.moveaxis(values, 0, -1) if np.ndim(coefficients) == 2 else values

    def root(self, coefficients, target, low, high):
        """Return sigma in [low, high] where the series equals target (a sign change there)."""
        return brentq(lambda s: float(self.evaluate(coefficients, s)) - target, low, high,
                      xtol=1e-15, rtol=4 * np.finfo(float).eps)


class _BudgetExhausted(Exception):
    """The integration used up MAX_INTEGRATION_EVALUATIONS."""


@dataclass(frozen=True)
class _Motion:
    """The integrated motion: dense sigma(t), sigma_dot(t), dissipated energy, and events."""

    solution: object
    duration: float
    peak_time: object
    end: str


def _integrate(series, physics, sigma_fold, sigma_stop, stop_kind):
    """Integrate the equation of motion from rest at sigma = 0 (see module docstring)."""
    c_v, f_c = physics.damping, physics.coulomb_friction
    mechanics = series.mechanics
    budget = iter(range(MAX_INTEGRATION_EVALUATIONS))

    def rhs(_, state):
        if next(budget, None) is None:
            raise _BudgetExhausted
        s, v, _ = state.tolist()     # Python floats: this is the hot path
        mass, mass_p, potential_p, qp = mechanics(s)
        direction = 1.0 if v >= 0.0 else -1.0
        friction = c_v * qp * qp * v + f_c * abs(qp) * direction
        return [v, (-0.5 * mass_p * v * v - potential_p - friction) / mass, friction * v]

    def fold(_, state):
        return state[0] - sigma_fold

    def stop(_, state):
        return state[0] - sigma_stop

    def reversal(t, state):
        return state[1] if t > 0.0 else 1.0

    stop.terminal, reversal.terminal = True, True
    reversal.direction = -1.0
    events = [stop, reversal] + ([fold] if sigma_fold is not None else [])
    try:
        solution = solve_ivp(rhs, (0.0, physics.max_duration), np.zeros(3), method='DOP853',
                             rtol=INTEGRATION_RTOL,
                             atol=1e-2 * INTEGRATION_RTOL, dense_output=True, events=events)
    except _BudgetExhausted:
        raise SimulationError(
            f'the equation of motion is too stiff to integrate within '
            f'{MAX_INTEGRATION_EVALUATIONS} evaluations (damping {c_v:g} N s/m, platform '
            f'{physics.platform_mass:g} kg, slider {physics.slider_mass:g} kg): use less '
            f'damping or a heavier platform') from None
    if solution.status < 0:
        raise SimulationError(f'the equation of motion could not be integrated: '
                              f'{solution.message}')
    duration = float(solution.t[-1])
    if solution.t_events[0].size:
        end = stop_kind
    elif solution.t_events[1].size:
        end = 'reversal'
    else:
        end = 'timeout'
    peak_time = (float(solution.t_events[2][0])
                 if sigma_fold is not None and solution.t_events[2].size else None)
    return _Motion(solution.sol, duration, peak_time, end)


def _exact_point(curve, series, sigma, order, target):
    """
    Polish a root sigma of q (order 0) or dq/dsigma (order 1) = target on the exact curve.

    Newton with exact curve evaluations from the series root; returns (sigma, y (4,)).
    """
    y = series.evaluate(series.y, sigma)
    for _ in range(4):
        y = curve.project(np.array([sigma]), y[None, :])[0]
        data = curve.derivatives(y[None, :])
        values = (y[3], data['yp'][0, 3], data['ypp'][0, 3])
        step = -(curve.scale * values[order] - target) / (curve.scale * values[order + 1])
        sigma += step
        if abs(step) < 1e-14:
            break
    return sigma, curve.project(np.array([sigma]), y[None, :])[0]


def _end_of_motion(curve, series, sigma_nodes, sigma_from, target):
    """
    Return the first sigma > sigma_from (exact on the curve) where q crosses `target` (m).

    The trace stops at the first node beyond the target, measured from the nodes' own maximum;
    the exact fold lies a little higher, so the crossing can lie in any interval after the
    fold, not only the last one: search the series at the nodes from `sigma_from` on.
    """
    grid = np.concatenate([[sigma_from], sigma_nodes[sigma_nodes > sigma_from]])
    offset = series.evaluate(series.q, grid) - target
    sign = np.sign(offset[0]) if offset[0] != 0.0 else np.sign(offset[1])
    crossed = np.flatnonzero(np.sign(offset[1:]) != sign)
    if not crossed.size:
        raise SimulationError(f'the released joint does not reach {target:.9g} m along the '
                              f'traced curve (its end of motion)')
    k = int(crossed[0])
    if offset[k + 1] == 0.0:
        guess = float(grid[k + 1])
    else:
        guess = series.root(series.q, target, grid[k], grid[k + 1])
    sigma_stop, _ = _exact_point(curve, series, guess, 0, target)
    return sigma_stop


def _checked_release(released, q_locked, start, physics):
    """Return (released, q_locked (2,), start) of one release within the joint limits (m)."""
    if np.ndim(released) != 0:
        raise ValueError(f'released joint must be 0, 1 or 2, got {released!r}')
    released, q_locked = checked_release(released, q_locked)
    released, q_locked = int(released[0]), q_locked[0]
    start = float(np.mean(q_locked)) if start is None else float(start)
    lower, upper = physics.joint_limits
    for name, value in (('q_locked[0]', q_locked[0]), ('q_locked[1]', q_locked[1]),
                        ('start', start)):
        if not (math.isfinite(value) and lower <= value <= upper):
            raise ValueError(f'{name} = {value!r} m lies outside joint_limits '
                             f'[{lower}, {upper}] m')
    return released, q_locked, start


@one_blas_thread
def simulate_release(robot, released, q_locked, *, rate_hz=1000.0, encoder_resolution=0.0,
                     encoder_noise_std=0.0, seed=None, start=None, **physics):
    """
    Simulate one release of `robot` (the true parameters, of either kinematic model) under gravity.

    `released` in {0, 1, 2}; `q_locked` the two locked readings (m) in increasing joint order;
    `start` the released joint's reading at the release (m; default their mean); `rate_hz` the
    encoder sample rate (Hz); `encoder_resolution` (m, 0 = none) and `encoder_noise_std` (m)
    the encoder model, applied to every joint; `seed` for the noise; `physics` overrides of
    :class:`ReleasePhysics` fields. Returns a :class:`ReleaseResult`. Raises ValueError on bad
    input and SimulationError when the start does not assemble or the curve cannot be traced.
    """
    physics = ReleasePhysics.from_options(physics)
    rate_hz = checked_rate(rate_hz)
    encoder_resolution, encoder_noise_std = checked_encoder(encoder_resolution, encoder_noise_std)
    released, q_locked, start = _checked_release(released, q_locked, start, physics)

    curve = _ReleaseCurve(robot, released, q_locked)
    q_start = curve.readings(np.array([0.0, 0.0, 0.0, start / curve.scale]))
    try:
        lam_start = forward_kinematics(robot, q_start).lam
    except KinematicsError as error:
        raise SimulationError(f'the release start {q_start.tolist()} m does not assemble in '
                              f'the working mode: {error}') from None
    y0 = np.append(lam_start, start / curve.scale)
    nodes, tangents = _trace(curve, y0, physics)

    # The curve parameter: sigma along the chord, regular wherever c . t > 0.
    chord = nodes[-1] - nodes[0]
    curve.set_direction(y0, chord / np.linalg.norm(chord))
    if np.min(tangents @ curve.direction) < MIN_PARAMETER_ALIGNMENT:
        raise SimulationError('the release curve turns too far for a single regular '
                              f'parameter (chord . tangent < {MIN_PARAMETER_ALIGNMENT})')
    node_data = curve.derivatives(nodes)
    sigma_nodes = curve.sigma(nodes)
    sigma_nodes[0] = 0.0
    node_guess = CubicHermiteSpline(sigma_nodes, nodes, node_data['yp'])
    series = _CurveSeries(curve, physics, float(sigma_nodes[-1]), node_guess)

    # Special points, exact on the curve: the fold (first sign change of dq/dsigma at the
    # nodes) and the end of the motion (retracted by the margin, or a joint limit).
    q_nodes = nodes[:, 3] * curve.scale
    slope_nodes = node_data['yp'][:, 3] * curve.scale
    lower, upper = physics.joint_limits
    sigma_fold = true_peak = None
    falling = np.flatnonzero(slope_nodes[1:] <= 0.0)
    if falling.size:
        k = int(falling[0])
        guess = series.root(series.q_slope, 0.0, sigma_nodes[k], sigma_nodes[k + 1])
        sigma_fold, y_fold = _exact_point(curve, series, guess, 1, 0.0)
        true_peak = float(y_fold[3] * curve.scale)
    if q_nodes[-1] > upper or q_nodes[-1] < lower:
        target, stop_kind = (upper if q_nodes[-1] > upper else lower), 'limit'
        sigma_from = 0.0
    elif true_peak is not None:
        target, stop_kind = true_peak - physics.retract_margin, 'retracted'
        sigma_from = sigma_fold
    else:
        raise SimulationError('the release curve was traced past its fold, but no fold was '
                              'found on it')
    sigma_stop = _end_of_motion(curve, series, sigma_nodes, sigma_from, target)
    if sigma_fold is not None and sigma_fold >= sigma_stop:
        sigma_fold = true_peak = None

    mass0, _, potential_p0, slope0 = series.mechanics(0.0)
    driving_force = float(-potential_p0 / slope0)
    if driving_force > physics.coulomb_friction:
        motion = _integrate(series, physics, sigma_fold, sigma_stop, stop_kind)
    else:
        motion = None
    outcome, reason = _outcome(motion, physics, driving_force)
    if outcome is not ReleaseOutcome.PASSED_FOLD:
        true_peak = None
    duration = 0.0 if motion is None else motion.duration

    # Sample at the encoder rate: hold, motion, hold; every sample projected onto f = 0.
    release_time = physics.hold_before
    end_time = release_time + duration
    count = int(math.floor((end_time + physics.hold_after) * rate_hz + 1e-9)) + 1
    t = np.arange(count) / rate_hz
    if motion is None:
        state = np.zeros((3, count))
    else:
        state = motion.solution(np.clip(t - release_time, 0.0, duration))
        state[:, t >= end_time] = motion.solution(duration)[:, None]
    speed = np.where((t > release_time) & (t < end_time), state[1], 0.0)
    y = curve.project(state[0], series.evaluate(series.y, state[0]))
    # At rest at the start (sigma 0) the samples are the start itself, bit for bit: Newton's
    # projection lands within rounding of it, and (start / scale) * scale need not be start.
    at_start = state[0] == 0.0
    y[at_start] = y0
    sample_data = curve.derivatives(y)
    terms = sample_data['terms']
    residual = np.max(np.abs(terms.f), axis=-1)
    if not np.all(residual <= SAMPLE_RESIDUAL_TOLERANCE):
        raise SimulationError(f'a sample left the closure manifold (residual '
                              f'{residual.max():.3g} m^2)')
    mass, _, potential, _, _, slope, _ = _mechanics(curve, physics, sample_data)
    q_true = curve.readings(y)
    q_true[at_start, released] = start
    velocity = np.zeros_like(q_true)
    velocity[:, released] = slope * speed
    q = encoder_readings(q_true, encoder_resolution, encoder_noise_std,
                         np.random.default_rng(seed))
    return ReleaseResult(
        released=released, q_locked=q_locked, start=start, rate_hz=rate_hz, t=t, q=q,
        q_true=q_true, velocity=velocity, lam=y[:, :3].copy(),
        height=terms.joints[..., 2].mean(axis=-1), residual=residual,
        kinetic_energy=0.5 * mass * speed ** 2, potential_energy=potential - potential[0],
        dissipated_energy=state[2], outcome=outcome, reason=reason, true_peak=true_peak,
        peak_time=None if true_peak is None else release_time + motion.peak_time,
        release_time=release_time, end_time=end_time, driving_force=driving_force,
        encoder_resolution=encoder_resolution, encoder_noise_std=encoder_noise_std,
        physics=physics)


def _outcome(motion, physics, driving_force):
    """Return (ReleaseOutcome, reason sentence) of an integrated motion (None: never moved)."""
    if motion is None:
        if driving_force > 0.0:
            return ReleaseOutcome.STALLED, (
                f'static friction holds the joint: driving force {driving_force:.4g} N <= '
                f'coulomb_friction {physics.coulomb_friction:.4g} N')
        return ReleaseOutcome.STALLED, (
            f'gravity does not extend the released joint (driving force {driving_force:.4g} N)')
    if motion.peak_time is not None:
        return ReleaseOutcome.PASSED_FOLD, {
            'retracted': f'passed the fold and retracted by {physics.retract_margin:g} m',
            'limit': 'passed the fold, then reached a joint limit',
            'reversal': 'passed the fold, then stopped',
            'timeout': 'passed the fold, then ran out of max_duration',
        }[motion.end]
    if motion.end == 'limit':
        lower, upper = physics.joint_limits
        return ReleaseOutcome.HIT_LIMIT, (f'the released joint reached a joint limit before '
                                          f'the fold (joint_limits [{lower:g}, {upper:g}] m)')
    if motion.end == 'reversal':
        return ReleaseOutcome.STALLED, 'the motion stopped before the fold'
    return ReleaseOutcome.STALLED, (f'the fold was not reached within max_duration '
                                    f'{physics.max_duration:g} s')
