"""Rigid-body model of one leg hanging from the hip: gravity torques for the controller, mass matrix
and bias forces for the simulated exoskeleton.

Bodies: the thigh (moved by the hip joint) and the shank with the foot rigidly on it (moved by the
knee; the passive ankle holds the foot at right angles to the shank in the air). Coordinates
q = (hip flexion, knee flexion) [rad]; x forward, z up, origin at the hip axis. Link masses, centres of
mass and inertias come from ``LegConfig``.
"""

import numpy as np

from .config import LegConfig

GRAVITY_M_S2 = 9.81
"""Standard gravity [m/s²]."""

# d(segment angles)/dq: the thigh's angle is the hip angle, the shank's is hip minus knee.
_ANGLES_FROM_Q = np.array([[1.0, 0.0], [1.0, -1.0]])


def _bodies(leg: LegConfig):
    """Each body as (mass, inertia, segment index of its own rotation, position terms); a term
    (k, along, forward) adds along·u(phi_k) + forward·f(phi_k), with u(phi) = (sin, -cos) pointing
    down the segment and f(phi) = (cos, sin) at right angles, forward."""
    return (
        (leg.thigh_mass_kg, leg.thigh_inertia_kgm2, 0, ((0, leg.thigh_com_m, 0.0),)),
        (leg.shank_mass_kg, leg.shank_inertia_kgm2, 1, ((0, leg.thigh_length_m, 0.0), (1, leg.shank_com_m, 0.0))),
        (leg.foot_mass_kg, leg.foot_inertia_kgm2, 1,
         ((0, leg.thigh_length_m, 0.0), (1, leg.shank_length_m + leg.foot_com_down_m, leg.foot_com_forward_m))),
    )


def _com_jacobian(terms, phi: np.ndarray) -> np.ndarray:
    """d(centre of mass)/dq, shape (2 [x, z], 2 [hip, knee]) [m/rad]."""
    by_angle = np.zeros((2, 2))
    for k, along, forward in terms:
        u = np.array([np.sin(phi[k]), -np.cos(phi[k])])
        f = np.array([np.cos(phi[k]), np.sin(phi[k])])
        by_angle[:, k] += along * f - forward * u  # du/dphi = f, df/dphi = -u
    return by_angle @ _ANGLES_FROM_Q


def gravity_torques(q: np.ndarray, leg: LegConfig, gravity_m_s2: float = GRAVITY_M_S2) -> np.ndarray:
    """Joint torques that hold the leg still against gravity, dV/dq.

    Args:
        q: (hip flexion, knee flexion) [rad], shape (2,).
        leg: Link masses and centres of mass.
        gravity_m_s2: Gravity [m/s²].

    Returns:
        (hip, knee) torques [N·m], shape (2,), positive in the flexion sense.
    """
    phi = _ANGLES_FROM_Q @ np.asarray(q, dtype=float)
    torques = np.zeros(2)
    for mass, _, _, terms in _bodies(leg):
        torques += mass * gravity_m_s2 * _com_jacobian(terms, phi)[1]
    return torques


def _mass_matrix_and_knee_derivative(knee: float, leg: LegConfig) -> tuple[np.ndarray, np.ndarray]:
    """M and dM/d(knee) [kg·m²/rad], each shape (2, 2); M depends on the knee angle alone.

    With b_k = d(com)/d(phi_k), M = sum m A' (b_k . b_l) A + I r r' (A = d(phi)/dq, r the body's
    rotation row of A); the only pose-dependent product is b_0 . b_1 = a0 (a1 cos(knee) + f1 sin(knee))
    for terms a0·u(phi_0) and a1·u(phi_1) + f1·f(phi_1).
    """
    inertia, derivative = np.zeros((2, 2)), np.zeros((2, 2))
    for mass, body_inertia, segment, terms in _bodies(leg):
        along, forward = np.zeros(2), np.zeros(2)
        for k, a, f in terms:
            along[k] += a
            forward[k] += f
        cross = along[0] * (along[1] * np.cos(knee) + forward[1] * np.sin(knee))
        cross_rate = along[0] * (-along[1] * np.sin(knee) + forward[1] * np.cos(knee))
        gram = np.array([[along[0] ** 2 + forward[0] ** 2, cross], [cross, along[1] ** 2 + forward[1] ** 2]])
        rotation = _ANGLES_FROM_Q[segment]
        inertia += mass * _ANGLES_FROM_Q.T @ gram @ _ANGLES_FROM_Q + body_inertia * np.outer(rotation, rotation)
        derivative += mass * cross_rate * _ANGLES_FROM_Q.T @ np.array([[0.0, 1.0], [1.0, 0.0]]) @ _ANGLES_FROM_Q
    return inertia, derivative


def mass_matrix(q: np.ndarray, leg: LegConfig) -> np.ndarray:
    """Joint-space inertia M(q) [kg·m²], shape (2, 2)."""
    return _mass_matrix_and_knee_derivative(float(q[1]), leg)[0]


def bias_torques(q: np.ndarray, qd: np.ndarray, leg: LegConfig, gravity_m_s2: float = GRAVITY_M_S2) -> np.ndarray:
    """Coriolis, centrifugal and gravity torques c(q, qd) with M qdd + c = tau [N·m], shape (2,).

    Lagrange: (dM/dt) qd - 1/2 d(qd' M qd)/dq, where only dM/d(knee) is non-zero.
    """
    q, qd = np.asarray(q, dtype=float), np.asarray(qd, dtype=float)
    _, dm_dknee = _mass_matrix_and_knee_derivative(float(q[1]), leg)
    velocity_terms = dm_dknee @ qd * qd[1] - 0.5 * np.array([0.0, qd @ dm_dknee @ qd])
    return velocity_terms + gravity_torques(q, leg, gravity_m_s2)
