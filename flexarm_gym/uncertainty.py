"""How much of the momentum residual the model's parameter uncertainty can explain.

With a plant whose lumped constants are off from the monitor's nominal model, the residual of a
fault-free run is not zero but the (Kr-filtered) torque the wrong constants leave unexplained,
and that torque follows the motion: large when the arm accelerates, small at rest. A constant
threshold has to sit above its largest value over a whole episode; a threshold that follows it
can sit far lower most of the time, and so see smaller faults.

The residual is affine in the constants it uses: M(q) is linear in J1t, J2t, h3 and h, the
modal rows of K q and D qd in omega^2 and zeta omega, the modal rows of G u in phi'(0). So the
residual that an error ``delta_k`` of constant k adds is ``-s_k(t) delta_k / std_k`` to first
order (exactly, for the linear ones), where ``s_k`` is the residual of the model with constant
k moved by its relative std minus the nominal residual, both computed from the same measured
(or estimated) samples and commanded torques. With independent errors of relative std
``std_k`` the fault-free residual at time t then has the standard deviation

    sigma_i(t) = sqrt(sum_k s_{k,i}(t)^2),   i = joint 1, joint 2,

and :class:`ResidualUncertainty` runs the compiled residual kernel once per perturbed constant
to track it alongside the monitor's own residual. ``threshold_i(t) = base_i + scale *
sigma_i(t)`` is then the state-dependent threshold of :class:`flexarm_gym.wrappers.ResidualMonitor`
(``uncertainty=...``). Sensor noise and what the model leaves out altogether (more modes, joint
friction, an observer's estimation error) are not in sigma: ``base`` covers them, and
:mod:`flexarm_gym.calibration` picks base and checks the scale on fault-free runs.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from flexarm_gym.engine import residual_update
from flexarm_gym.kernels import pack_model
from flexarm_gym.model import FlexarmModel
from flexarm_gym.validation import relative_std_spec

__all__ = ["UNCERTAIN_PARAMETERS", "ResidualUncertainty", "uncertainty_spec"]

#: The lumped constants the residual depends on, hence the ones whose uncertainty it can see
#: (``phil`` and the lengths enter only the sensors and the contacts). A subset of
#: :data:`flexarm_gym.env.MODEL_ERROR_PARAMETERS`, with the same meaning.
UNCERTAIN_PARAMETERS = ("J1t", "J2t", "h3", "h", "omega", "zeta", "phi0p")


def uncertainty_spec(value: Any) -> dict[str, float] | None:
    """Relative std per constant, from None, one number (all of them) or a dict.

    Args:
        value: None (no uncertainty), a relative std in [0, 1) for every constant of
            :data:`UNCERTAIN_PARAMETERS`, or ``{name: relative std}`` over those names.

    Returns:
        ``{name: std}`` with the zero stds left out, or None if none is left.

    Raises:
        ValueError: For an unknown name, or a std that is not a number in [0, 1).
    """
    stds = relative_std_spec(
        "uncertainty", value, UNCERTAIN_PARAMETERS, 1.0, "a relative std of the model"
    )
    out = {name: std for name, std in (stds or {}).items() if std > 0.0}
    return out or None


def _perturbed_models(
    model: FlexarmModel, stds: dict[str, float]
) -> list[tuple[str, FlexarmModel]]:
    """One model per uncertain scalar (each per-mode entry on its own), moved by its std."""
    out = []
    for name, std in stds.items():
        value = np.array(getattr(model, name), dtype=float)
        if value.ndim == 0:
            out.append((name, dataclasses.replace(model, **{name: float(value) * (1.0 + std)})))
            continue
        for i in range(value.size):
            moved = value.copy()
            moved[i] *= 1.0 + std
            label = f"{name}[{i}]"
            out.append((label, dataclasses.replace(model, **{name: tuple(moved.tolist())})))
    return out


class ResidualUncertainty:
    """Track sigma(t), the residual's standard deviation due to parameter uncertainty.

    Feed it, after every monitor update, the same samples and the nominal residual; it advances
    one residual per perturbed constant (in the layout of
    :func:`flexarm_gym.engine.residual_update`, one env) and returns sigma of the joint rows.

    Args:
        model: The monitor's nominal model.
        stds: Relative std per constant, as :func:`uncertainty_spec` returns it.
        gain: The monitor's Kr (1/s).
        dt: Sample period (s).
    """

    def __init__(self, model: FlexarmModel, stds: dict[str, float], gain: float, dt: float):
        self.model = model
        self.stds = dict(stds)
        self.gain = float(gain)
        self.dt = float(dt)
        perturbed = _perturbed_models(model, self.stds)
        #: Labels of the perturbed constants, e.g. ``"J1t"``, ``"h[0]"``.
        self.labels = [label for label, _ in perturbed]
        self._packed = [pack_model(m).args for _, m in perturbed]
        self._R = np.zeros((len(perturbed), 1, model.nq))
        self._never = np.full((1, 2), np.inf)
        self._detection = np.full((1, 2), np.nan)
        self._first = np.full(1, np.nan)
        self._peak = np.zeros((1, 2))
        self._work_rows = 0
        self.sigma = np.zeros(2)
        #: Per constant, the joint rows of its sensitivity s_k (len(labels), 2) (N m).
        self.sensitivity = np.zeros((len(perturbed), 2))

    def reset(self) -> None:
        """Zero the perturbed residuals (with the monitor's residual)."""
        self._R[:] = 0.0
        self.sigma = np.zeros(2)
        self.sensitivity = np.zeros((len(self.labels), 2))

    def update(
        self,
        q: np.ndarray,
        qd: np.ndarray,
        n_substeps: np.ndarray,
        first_substep: np.ndarray,
        u_commanded: np.ndarray,
        nominal: np.ndarray,
    ) -> np.ndarray:
        """Advance over one step's samples and return sigma (2,) (N m) at its end.

        Args:
            q: The configuration samples (1, k+1, nq), as the monitor passed them.
            qd: The velocity samples (1, k+1, nq).
            n_substeps: (1,) int array: k.
            first_substep: (1,) int array: the index of the step's first substep.
            u_commanded: (1, 2) held torque (N m).
            nominal: The monitor's complete residual after the same samples (nq,).
        """
        rows = q.shape[1]
        if self._work_rows != rows:
            self._p_work = np.empty((rows, self.model.nq))
            self._beta_work = np.empty((rows, self.model.nq))
            self._work_rows = rows
        for k, args in enumerate(self._packed):
            residual_update(
                *args, q, qd, n_substeps, first_substep, self.dt, u_commanded, self.gain,
                self._never, self._R[k], self._detection, self._first, self._p_work,
                self._beta_work, self._peak,
            )  # fmt: skip
        self.sensitivity = self._R[:, 0, :2] - nominal[:2]
        self.sigma = np.sqrt(np.sum(self.sensitivity**2, axis=0))
        return self.sigma
