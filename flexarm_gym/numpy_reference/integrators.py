"""Fixed-step integration of the Flexarm model (the reference numpy implementation).

The motor torque is held over a step (zero-order hold, as a digital controller applies it);
contact forces are held too, but their generalized force ``J(q)^T F`` is evaluated at every
stage of the integrator, because the Jacobian moves with the arm. A plant's joint friction
(:class:`~flexarm_gym.dynamics.plant_realism.JointFriction`), a function of the velocity, is
evaluated at every stage too.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from flexarm_gym.dynamics.model import FlexarmModel
from flexarm_gym.dynamics.plant_realism import JointFriction

#: A contact load acting during a step: (link, arc length s (m), world force F (2,) N).
Load = tuple[int, float, np.ndarray]


def generalized_force(
    model: FlexarmModel, q: np.ndarray, u: np.ndarray, loads: Sequence[Load] = ()
) -> np.ndarray:
    """Total generalized force G u + sum J^T F at configuration ``q``, (..., 2+n)."""
    return np.asarray(u, dtype=float) @ model.G.T + contact_generalized_force(model, q, loads)


def contact_generalized_force(
    model: FlexarmModel, q: np.ndarray, loads: Sequence[Load]
) -> np.ndarray:
    """Generalized force of the contact loads alone, sum J^T F, (..., 2+n)."""
    q = np.asarray(q, dtype=float)
    tau = np.zeros(q.shape)
    for link, s, force in loads:
        tau = tau + model.contact_generalized_force(q, link, s, force)
    return tau


def state_derivative(
    model: FlexarmModel,
    q: np.ndarray,
    qd: np.ndarray,
    u: np.ndarray,
    loads: Sequence[Load] = (),
    friction: JointFriction | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(qd, qdd) of the model under motor torques ``u`` (N m), contact ``loads`` and friction."""
    tau = generalized_force(model, q, u, loads)
    if friction is not None:
        tau = tau + friction.generalized_force(model.G, qd)
    return qd, model.forward_dynamics(q, qd, tau)


def rk4_step(
    model: FlexarmModel,
    q: np.ndarray,
    qd: np.ndarray,
    u: np.ndarray,
    dt: float,
    loads: Sequence[Load] = (),
    friction: JointFriction | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """One classical Runge-Kutta step of length ``dt`` (s) with ``u`` and ``loads`` held."""
    f = friction
    k1q, k1v = state_derivative(model, q, qd, u, loads, f)
    k2q, k2v = state_derivative(model, q + 0.5 * dt * k1q, qd + 0.5 * dt * k1v, u, loads, f)
    k3q, k3v = state_derivative(model, q + 0.5 * dt * k2q, qd + 0.5 * dt * k2v, u, loads, f)
    k4q, k4v = state_derivative(model, q + dt * k3q, qd + dt * k3v, u, loads, f)
    q_next = q + dt / 6 * (k1q + 2 * k2q + 2 * k3q + k4q)
    qd_next = qd + dt / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
    return q_next, qd_next
