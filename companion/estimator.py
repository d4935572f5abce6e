"""Relative-motion estimator from the image features alone (``outer.target_motion = "estimate"``).

What a real drone has: no target truth and no GPS velocity. Eq. (15) and (17) of the paper
give the relative motion in terms of the feature rates,

* (v_v - kappa_v) / z_d = -zeta_q_dot - sk(psi_dot e3) zeta_q      (from Eq. (15))
  i.e. x: psi_dot zeta_y - zeta_x_dot,  y: -psi_dot zeta_x - zeta_y_dot,  z: -zeta_z_dot
* kappa_psi = zeta_psi_dot + psi_dot                                 (from Eq. (17))

with psi_dot the vehicle yaw rate from the autopilot attitude. The feature rates come from a
critically damped alpha-beta tracker per channel (a type-2 filter: zero steady-state error on
ramps) run on the frame clock:

    predict  z- = z + dt z' + dt^2/2 a,  z'- = z' + dt a
    update   r = zeta - z-,  z = z- + alpha r,  z' = z'- + (beta/dt) r
    alpha = 1 - p^2,  beta = (1 - p)^2,  p = exp(-bandwidth dt)

which places both discrete poles at exp(-bandwidth dt), i.e. a double continuous pole at
-bandwidth. The model input a is zero (constant-rate model) unless the caller passes
``zeta_ddot_model`` (e.g. -OuterOutput.e_ddot_cmd of the previous frame, the feature
acceleration the outer loop imposed), which removes the lag on the vehicle's own motion.
The rate estimate of a sinusoid at w lags by about 2 w / bandwidth rad (0.1 rad for the
paper's target at 0.1 rad/s and bandwidth 2 rad/s).

In the loop, the lag matters: e_dot feeds the surface (20) and iota (26). On the paper's
scenario with an ideal attitude loop (tests/unit/companion/test_estimator.py), bandwidth
2 rad/s without the model input diverges; 5 rad/s and above, or 2 rad/s with
zeta_ddot_model = -e_ddot_cmd of the previous frame, track to |e| < 5e-3.

Output is a :class:`companion.ibvs.RelativeMotion` whose v_virtual - kappa equals the
estimate: v_virtual = z_d (v - kappa)/z_d estimated, kappa = 0, kappa_dot = 0 and
kappa_psi_dot = 0 (the target accelerations are unobservable from the features without the
vehicle's acceleration; they act on the loop as a bounded disturbance, |kappa_dot| = 3e-3
m/s^2 for the paper's target). Consequence in Eq. (29): the Coriolis term
m sk(psi_dot e3) v_v uses the relative velocity, an error of m psi_dot |kappa| (6e-3 N for
the paper). Never uses target truth.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace

from companion.ibvs import RelativeMotion

log = logging.getLogger(__name__)

Vec4 = tuple[float, float, float, float]


@dataclass(frozen=True)
class EstimatorState:
    """Tracker memory on the frame clock.

    t : stamp of the last accepted frame [s], None before the first.
    zeta_hat, zeta_dot_hat : filtered features and their rates (4,) [-, 1/s; psi: rad, rad/s].
    estimate : the last output (None before the first frame).
    rejected : count of frames rejected for a non-increasing stamp.
    """

    t: float | None = None
    zeta_hat: Vec4 = (0.0, 0.0, 0.0, 0.0)
    zeta_dot_hat: Vec4 = (0.0, 0.0, 0.0, 0.0)
    estimate: RelativeMotion | None = None
    rejected: int = 0


def alpha_beta_gains(bandwidth: float, dt: float) -> tuple[float, float]:
    """(alpha, beta) of the critically damped tracker with both poles at exp(-bandwidth dt)."""
    p = math.exp(-bandwidth * dt)
    return 1.0 - p * p, (1.0 - p) ** 2


def _vec4(values, name: str) -> Vec4:
    out = tuple(float(v) for v in values)
    if len(out) != 4 or not all(math.isfinite(v) for v in out):
        raise ValueError(f"{name} must be 4 finite numbers, got {values!r}")
    return out  # type: ignore[return-value]


def _motion(zeta: Vec4, rate: Vec4, psi_dot: float, psi: float, z_d: float) -> RelativeMotion:
    zx, zy, _, _ = zeta
    rel = (psi_dot * zy - rate[0],  # (v - kappa)_x / z_d = -zeta_x_dot + psi_dot zeta_y, from Eq. (15)
           -psi_dot * zx - rate[1],  # (v - kappa)_y / z_d = -zeta_y_dot - psi_dot zeta_x, from Eq. (15)
           -rate[2])  # (v - kappa)_z / z_d = -zeta_z_dot, from Eq. (15)
    return RelativeMotion(v_virtual=(z_d * rel[0], z_d * rel[1], z_d * rel[2]),
                          kappa=(0.0, 0.0, 0.0), kappa_dot=(0.0, 0.0, 0.0),
                          kappa_psi=rate[3] + psi_dot,  # kappa_psi = zeta_psi_dot + psi_dot, from Eq. (17)
                          kappa_psi_dot=0.0, psi_dot=psi_dot, psi=psi)


def estimator_step(state: EstimatorState, zeta: Vec4, psi_dot: float, t: float, bandwidth: float, *,
                   z_d: float, psi: float, zeta_ddot_model: Vec4 | None = None,
                   max_gap_s: float = 0.5) -> tuple[EstimatorState, RelativeMotion]:
    """Advance the tracker with the features of the frame stamped t.

    Parameters
    ----------
    state : previous :class:`EstimatorState` (``EstimatorState()`` at start).
    zeta : features of this frame (zeta_psi continuous, as from compute_features).
    psi_dot : vehicle yaw rate [rad/s]; psi : vehicle yaw [rad] (autopilot attitude).
    t : frame stamp [s] (frame clock). bandwidth : filter bandwidth [rad/s]
        (``companion.estimator_bandwidth``). z_d : desired height [m].
    zeta_ddot_model : optional predicted feature acceleration over the step (4,) [1/s^2].
    max_gap_s : a gap longer than this (e.g. target lost) restarts the tracker at zeta with
        zero rates instead of differentiating across the gap [s].

    Returns
    -------
    (new state, :class:`RelativeMotion` estimate). A frame whose stamp does not increase is
    rejected (counted in ``rejected``, logged) and the previous estimate is returned.
    """
    z = _vec4(zeta, "zeta")
    for name, value in (("psi_dot", psi_dot), ("psi", psi), ("t", t)):
        if not math.isfinite(value):
            raise ValueError(f"estimator_step: {name} must be finite, got {value!r}")
    if not (math.isfinite(bandwidth) and bandwidth > 0.0):
        raise ValueError(f"estimator bandwidth must be > 0 rad/s, got {bandwidth!r}")
    if not (math.isfinite(z_d) and z_d > 0.0):
        raise ValueError(f"z_d must be > 0 m, got {z_d!r}")
    a = (0.0, 0.0, 0.0, 0.0) if zeta_ddot_model is None else _vec4(zeta_ddot_model, "zeta_ddot_model")

    if state.t is not None and state.estimate is not None:
        dt = t - state.t
        if dt <= 0.0:
            log.warning("estimator: frame stamp %.6f s does not follow %.6f s; frame rejected", t, state.t)
            return replace(state, rejected=state.rejected + 1), state.estimate
        if dt <= max_gap_s:
            alpha, beta = alpha_beta_gains(bandwidth, dt)
            zh, zdh = [], []
            for i in range(4):
                pred = state.zeta_hat[i] + dt * state.zeta_dot_hat[i] + 0.5 * dt * dt * a[i]
                pred_rate = state.zeta_dot_hat[i] + dt * a[i]
                resid = z[i] - pred
                zh.append(pred + alpha * resid)
                zdh.append(pred_rate + beta / dt * resid)
            est = _motion(z, tuple(zdh), psi_dot, psi, z_d)
            return replace(state, t=t, zeta_hat=tuple(zh), zeta_dot_hat=tuple(zdh), estimate=est), est
        log.info("estimator: %.3f s gap in the features, tracker restarted", dt)
    zero = (0.0, 0.0, 0.0, 0.0)
    est = _motion(z, zero, psi_dot, psi, z_d)
    return replace(state, t=t, zeta_hat=z, zeta_dot_hat=zero, estimate=est), est
