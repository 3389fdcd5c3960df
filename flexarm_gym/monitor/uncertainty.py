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

and the monitor (:mod:`flexarm_gym.monitor.core`) tracks it alongside its own residual: the
perturbed models of :func:`perturbed_models` are stacked after the nominal one and their
residuals run in the monitor's compiled sample loop. ``threshold_i(t) = base_i + scale *
sigma_i(t)`` is then the state-dependent threshold of
:class:`flexarm_gym.wrappers.ResidualMonitor`
(``uncertainty=...``). Sensor noise and what the model leaves out altogether (more modes, joint
friction, an observer's estimation error) are not in sigma: ``base`` covers them, and
:mod:`flexarm_gym.monitor.calibration` picks base and checks the scale on fault-free runs.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from flexarm_gym.dynamics.model import FlexarmModel
from flexarm_gym.validation import relative_std_spec

__all__ = ["UNCERTAIN_PARAMETERS", "perturbed_models", "uncertainty_spec"]

#: The lumped constants the residual depends on, hence the ones whose uncertainty it can see
#: (``phil`` and the lengths enter only the sensors and the contacts). A subset of
#: :data:`flexarm_gym.envs.flexarm_env.MODEL_ERROR_PARAMETERS`, with the same meaning.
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


def perturbed_models(model: FlexarmModel, stds: dict[str, float]) -> list[tuple[str, FlexarmModel]]:
    """One model per uncertain scalar (each per-mode entry on its own), moved by its std.

    Args:
        model: The monitor's nominal model.
        stds: Relative std per constant, as :func:`uncertainty_spec` returns it.

    Returns:
        ``(label, model)`` pairs, the labels e.g. ``"J1t"``, ``"h[0]"``, in the order of
        ``stds`` and of the modes.
    """
    out = []
    for name, std in stds.items():
        value = np.array(getattr(model, name), dtype=float)
        if value.ndim == 0:
            out.append(
                (
                    name,
                    dataclasses.replace(
                        model, **{name: float(value) * (1.0 + std)}, check_definite=False
                    ),
                )
            )
            continue
        for i in range(value.size):
            moved = value.copy()
            moved[i] *= 1.0 + std
            label = f"{name}[{i}]"
            out.append(
                (
                    label,
                    dataclasses.replace(
                        model, **{name: tuple(moved.tolist())}, check_definite=False
                    ),
                )
            )
    return out
