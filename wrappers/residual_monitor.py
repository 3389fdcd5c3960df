"""Momentum-based residual monitor: detection and isolation of actuator faults and collisions.

The residual of Gaz, Cristofaro, De Luca, eq. (16),

    r(t) = Kr ( p(t) - p(0) - int_0^t (G u + beta + r) dtau ),   beta = S^T qd - K q - D qd,

obeys rdot = Kr (tau_F - r): a first-order filter of the extra generalized force tau_F that
the model does not explain. For an actuator fault its joint rows converge to the delivered
minus the commanded torque; for a contact, to the joint rows of J^T F. The monitor knows only
its nominal model, the measured state and the commanded torque, never the simulator's truth.

It runs at the sensor rate (every physics substep of the env, 1 ms by default) whatever the
policy's rate, in the sampled form of :mod:`flexarm_gym.residual` (exact for a torque held
over each sample interval), computed by the compiled :func:`flexarm_gym.engine.residual_update`
that the vector env uses too.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from flexarm_gym.engine import residual_update
from flexarm_gym.env import StepSamples
from flexarm_gym.kernels import pack_model
from flexarm_gym.model import FlexarmModel
from flexarm_gym.observer import FlexarmEKF, estimate_step, start_at_rest
from flexarm_gym.residual import (
    DIAGNOSIS_LABELS,
    ISOLATION_LABELS,
    FaultIsolator,
    joint_thresholds,
)
from flexarm_gym.uncertainty import ResidualUncertainty, uncertainty_spec
from flexarm_gym.validation import nonnegative_number, positive_number
from flexarm_gym.wrappers._common import flexarm_base_and_model

__all__ = ["DIAGNOSIS_LABELS", "ISOLATION_LABELS", "STATE_SOURCES", "ResidualMonitor"]

#: Where the monitor takes (q, qd) from: the measured full state (the paper's assumption),
#: or a FlexarmEKF fed with the encoder and tip-sensor readings of every sample.
STATE_SOURCES = ("measured", "observer")

OBSERVATION_OPTIONS = (None, "residual", "residual_full")


class ResidualMonitor(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Attach the momentum residual, detection and isolation to a Flexarm env.

    Info keys added at reset and every step:

    * ``residual`` (2,): the joint residual r_theta of eq. (16) (N m).
    * ``residual_full`` (2+n,): the complete residual over all coordinates.
    * ``detected``: some |r_i| >= threshold_i now (eq. (22)); ``residual_exceeds`` per joint.
    * ``threshold`` (2,): the thresholds applied to the step's samples (N m): ``threshold``
      plus, with ``uncertainty``, ``uncertainty_scale * residual_uncertainty``; inf during
      the ``blanking`` window.
    * ``residual_uncertainty`` (2,): sigma_i, the residual's standard deviation that the
      model's parameter uncertainty explains (:mod:`flexarm_gym.uncertainty`), at the end of
      the step, from its samples, and applied to all of them (zeros without ``uncertainty``
      and during the ``blanking`` window).
    * ``residual_peak`` (2,): the largest |r_i| over the step's sensor samples (N m), what a
      recorder at the control rate needs to see every sample's residual.
    * ``isolation``: the paper's rule, one of :data:`flexarm_gym.residual.ISOLATION_LABELS`.
    * ``first_detection_time``: time (s) of the first sample above threshold, or None;
      ``joint_detection_times`` (2,): the same per joint (NaN until detected).
    * ``diagnosis``: from the complete residual, one of
      :data:`flexarm_gym.residual.DIAGNOSIS_LABELS`; tells a motor-2 fault from a contact on
      the forearm, which the joint residual cannot.
    * ``contact_estimate``: for ``diagnosis == "forearm_contact"``, a dict with ``link`` (2),
      ``position`` (estimated arc length, m) and ``force`` (least-squares world force, N);
      None otherwise.

    Detection times have the sensor resolution (``sim_dt``), not the policy's.

    Args:
        env: A Flexarm env (possibly wrapped) whose ``unwrapped`` exposes ``last_samples``.
        gain: Kr (1/s), the same for all rows; the residual's time constant is 1/Kr.
        threshold: r_th of eq. (22) (N m; the paper: 0.01), one for both joints or one per
            joint (2,), e.g. calibrated by :mod:`flexarm_gym.calibration`. With
            ``uncertainty`` it is the constant part of the threshold.
        model: The monitor's nominal model (default: the env's); another model makes a
            model-mismatch study. It must have the env's number of modes.
        observation: None, ``"residual"`` (append r_theta to the observation, for fault-aware
            policies) or ``"residual_full"`` (append the complete residual).
        contact_grid_step: Arc-length step of the forearm contact search (m).
        min_contact_position: Contacts closer than this to joint 2 (m) are not told from a
            motor-2 fault: there the contact's signature tends to the fault's.
        contact_misfit_ratio: A forearm contact is diagnosed when its fit's relative misfit is
            below this fraction of the motor-2 fault's.
        state_source: ``"measured"`` (default): the full state the env measures, the paper's
            assumption. ``"observer"``: an extended Kalman filter
            (:class:`flexarm_gym.observer.FlexarmEKF`, on the monitor's model) estimates
            (q, qd) at every sample from the encoders and the tip sensor (theta_c, y_tip,
            ``StepSamples.outputs``) and the commanded torque, and the residual runs on the
            estimates. The filter starts from the encoder readings with the forearm straight
            and at rest, where the env starts. By default it is the disturbance-augmented
            filter (``disturbance=True``: an unknown joint-torque state d entering as
            G (u + d), random walk 300 N m/s^0.5), so a fault's torque is explained as d, not
            as spurious motion of the other joint; the residual is still the momentum
            residual of the estimated (q, qd). Noise-free on the paper's cases it reproduces
            the full-state isolation (the other joint's residual stays below 0.006 N m) with
            detection at most 6 ms after the full-state monitor and a fault-free floor of
            2e-7 N m; after the tip contact of case 4 ends (27 s), which d cannot represent,
            the residual takes about 0.6 s to fall back under the threshold. The bandwidth
            that buys this amplifies sensor noise: with 1e-3 rad encoder/tip noise the
            fault-free residual has a std of several N m. For noisy sensors use a slow
            disturbance state and a low gain, e.g. ``observer={"disturbance_std": 0.3,
            "measurement_noise": (1e-3, 1e-3)}``, ``gain=5``, ``blanking=1``, with
            calibrated thresholds (``scripts/calibrate_thresholds.py --preset
            noisy-observer``, the README's measured-output study).
        observer: Arguments of FlexarmEKF (disturbance, disturbance_std, process_noise,
            measurement_noise, ...), with ``state_source="observer"``; default
            ``{"disturbance": True}``.
        blanking: Start-up window (s, default 0): no detection until the first step that
            ends at or after it, and the residual (and sigma) restart from zero there. It
            hides the start-up transient of the observer (tens of N m for the first 0.3 s
            while its estimate converges) and of the controller.
        uncertainty: None, or the relative std of the monitor's model constants (one number
            for all of :data:`flexarm_gym.uncertainty.UNCERTAIN_PARAMETERS`, or a dict per
            name): the threshold becomes state-dependent, ``threshold_i + uncertainty_scale *
            sigma_i(t)``, with sigma the residual that errors of that size explain now. Costs
            one more residual per uncertain constant (11 for the 2-mode model).
        uncertainty_scale: The factor on sigma (default 3).
    """

    def __init__(
        self,
        env: gym.Env,
        gain: float = 100.0,
        threshold: float = 0.01,
        model: FlexarmModel | None = None,
        observation: str | None = None,
        contact_grid_step: float = 0.002,
        min_contact_position: float = 0.05,
        contact_misfit_ratio: float = 0.5,
        state_source: str = "measured",
        observer: dict[str, Any] | None = None,
        blanking: float = 0.0,
        uncertainty: float | dict[str, float] | None = None,
        uncertainty_scale: float = 3.0,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self,
            gain=gain,
            threshold=threshold,
            model=model,
            observation=observation,
            contact_grid_step=contact_grid_step,
            min_contact_position=min_contact_position,
            contact_misfit_ratio=contact_misfit_ratio,
            state_source=state_source,
            observer=observer,
            blanking=blanking,
            uncertainty=uncertainty,
            uncertainty_scale=uncertainty_scale,
        )
        gym.Wrapper.__init__(self, env)
        base, self.model = flexarm_base_and_model(env, model, "ResidualMonitor", "monitor")
        self.gain = positive_number("gain", gain)
        #: The threshold as given (one number or two); :attr:`thresholds` per joint.
        self.threshold = threshold
        self.thresholds = joint_thresholds(threshold)
        self.blanking = nonnegative_number("blanking", blanking)
        self.uncertainty_scale = nonnegative_number("uncertainty_scale", uncertainty_scale)
        stds = uncertainty_spec(uncertainty)
        self.uncertainty = stds
        if observation not in OBSERVATION_OPTIONS:
            raise ValueError(
                f"observation must be one of {OBSERVATION_OPTIONS}, got {observation!r}"
            )
        self.observation = observation
        self.isolator = FaultIsolator(
            self.model,
            self.thresholds,
            contact_grid_step=contact_grid_step,
            min_contact_position=min_contact_position,
            contact_misfit_ratio=contact_misfit_ratio,
        )

        if observation is not None:
            extra = 2 if observation == "residual" else self.model.nq
            low = np.concatenate([env.observation_space.low, np.full(extra, -1e3, np.float32)])
            high = np.concatenate([env.observation_space.high, np.full(extra, 1e3, np.float32)])
            self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self._kernel_model = pack_model(self.model)
        self._dt = float(base.sim_dt)
        if state_source not in STATE_SOURCES:
            raise ValueError(f"state_source must be one of {STATE_SOURCES}, got {state_source!r}")
        self.state_source = state_source
        if state_source == "observer":
            if not isinstance(observer, dict | None):
                raise ValueError(
                    f"observer must be None or a dict of FlexarmEKF arguments, got {observer!r}"
                )
            # The observer knows what the monitor knows: its nominal model.
            settings = {"disturbance": True, **(observer or {})}
            self.observer = FlexarmEKF(self.model, dt=self._dt, **settings)
        elif observer is not None:
            raise ValueError("observer settings need state_source='observer'")
        else:
            self.observer = None
        #: The :class:`flexarm_gym.uncertainty.ResidualUncertainty` behind sigma(t), or None.
        self.envelope = (
            None if stds is None else ResidualUncertainty(self.model, stds, self.gain, self._dt)
        )
        self._work_shape: tuple[int, ...] = ()
        # Scratch of the dry run that gives sigma at a step's end (no detection there).
        self._probe = np.zeros((1, self.model.nq))
        self._probe_detection = np.full((1, 2), np.nan)
        self._probe_first = np.full(1, np.nan)
        self._never = np.full((1, 2), np.inf)
        self._n_substeps = np.zeros(1, dtype=np.int64)
        self._first_substep = np.zeros(1, dtype=np.int64)
        self._reset_state()

    # ------------------------------------------------------------------ state

    def _reset_state(self) -> None:
        # Batches of one env, in the layout of the compiled residual_update.
        self._R = np.zeros((1, self.model.nq))
        self._joint_detection = np.full((1, 2), np.nan)
        self._first_detection = np.full(1, np.nan)
        self._step_peak = np.zeros((1, 2))
        self._sigma = np.zeros(2)
        self._armed = self.blanking == 0.0
        # The thresholds applied to the current step's samples, (1, 2) for the kernel.
        self._applied = np.full((1, 2), np.inf)
        self._set_thresholds()
        self._reported = self._pending
        if self.envelope is not None:
            self.envelope.reset()
        self._started = False

    def _set_thresholds(self) -> None:
        """The thresholds for the next step: inf until armed, base + scale * sigma after."""
        if not self._armed:
            self._applied[0] = np.inf
        else:
            self._applied[0] = self.thresholds + self.uncertainty_scale * self._sigma
        # What the info of the step they are applied to reports, as floats (computed here,
        # when they change, not every step).
        applied, sigma = self._applied[0], self._sigma
        self._pending = (float(applied[0]), float(applied[1]), float(sigma[0]), float(sigma[1]))

    @property
    def _r(self) -> np.ndarray:
        return self._R[0]

    @property
    def residual_full(self) -> np.ndarray:
        """The complete residual now (a copy), (2+n,)."""
        return self._r.copy()

    # ------------------------------------------------------------------ gymnasium API

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset the env and the residual; p(0) is taken from the first measurement."""
        obs, info = self.env.reset(seed=seed, options=options)
        self._reset_state()
        # p(0) is implicit: every step's first sample is the previous step's last, and the
        # first step's is the state at reset.
        self._started = True
        samples = self.env.unwrapped.last_samples
        q_now = samples.q[-1]
        if self.observer is not None:
            start_at_rest(self.observer, samples.outputs[-1])
            q_now = self.observer.q
        return self._observe(obs), self._annotate(info, q_now)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Step the env and update the residual at every sensor sample of the step."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        samples = self.env.unwrapped.last_samples
        if self.observer is not None:
            samples = self._estimate(samples)
        self._update(samples)
        return (
            self._observe(obs),
            reward,
            terminated,
            truncated,
            self._annotate(info, samples.q[-1]),
        )

    # ------------------------------------------------------------------ residual

    def _estimate(self, samples: StepSamples) -> StepSamples:
        """The step's samples with (q, qd) replaced by the observer's estimates."""
        q, qd = estimate_step(self.observer, samples)
        return dataclasses.replace(samples, q=q, qd=qd)

    def _update(self, samples: Any) -> None:
        if not self._started:
            raise gym.error.ResetNeeded("call reset() before step()")
        k = len(samples.time) - 1
        if k == 0:
            return
        n_samples = (k + 1,)
        if self._work_shape != n_samples:
            self._p_work = np.empty((k + 1, self.model.nq))
            self._beta_work = np.empty((k + 1, self.model.nq))
            self._work_shape = n_samples
        self._n_substeps[0] = k
        self._first_substep[0] = samples.first_substep
        q, qd = samples.q[None], samples.qd[None]
        u = np.ascontiguousarray(samples.u_commanded[:1])
        end_time = (samples.first_substep + k) * self._dt
        arming = not self._armed and end_time >= self.blanking - 1e-12
        if self.envelope is not None and self._armed:
            # sigma at the end of the step, from the same samples, sets the thresholds of all
            # of them: the decision is taken at the step's end, when all are in. The nominal
            # residual there comes from a dry run on a copy (one kernel call of 12).
            self._probe[:] = self._R
            residual_update(
                *self._kernel_model.args, q, qd, self._n_substeps, self._first_substep,
                self._dt, u, self.gain, self._never, self._probe, self._probe_detection,
                self._probe_first, self._p_work, self._beta_work, self._step_peak,
            )  # fmt: skip
            self._sigma = self.envelope.update(
                q, qd, self._n_substeps, self._first_substep, u, self._probe[0]
            )
            self._set_thresholds()
        residual_update(
            *self._kernel_model.args, q, qd, self._n_substeps, self._first_substep, self._dt,
            u, self.gain, self._applied, self._R, self._joint_detection, self._first_detection,
            self._p_work, self._beta_work, self._step_peak,
        )  # fmt: skip
        # What this step's info reports: the thresholds just applied and their sigma.
        self._reported = self._pending
        if arming:
            # Restart the residual (p(0) is this sample) and sigma from zero, and arm.
            self._armed = True
            self._R[:] = 0.0
            self._sigma = np.zeros(2)
            if self.envelope is not None:
                self.envelope.reset()
            self._set_thresholds()

    # ------------------------------------------------------------------ outputs

    def _observe(self, obs: np.ndarray) -> np.ndarray:
        if self.observation is None:
            return obs
        extra = self._r[:2] if self.observation == "residual" else self._r
        return np.concatenate([obs, np.clip(extra, -1e3, 1e3)]).astype(np.float32)

    def _annotate(self, info: dict[str, Any], q_measured: np.ndarray) -> dict[str, Any]:
        r = self._R[0]
        th0, th1, sigma0, sigma1 = self._reported
        # Python scalars: this runs every step, and numpy costs microseconds on 2-vectors.
        e0, e1 = abs(float(r[0])) >= th0, abs(float(r[1])) >= th1
        exceeds = np.array([e0, e1])
        if e0 or e1:
            diagnosis, estimate = self.isolator.diagnose(r, q_measured, np.array([th0, th1]))
        else:
            diagnosis, estimate = "none", None
        first = float(self._first_detection[0])
        peak = self._step_peak[0]
        extra = np.array([th0, th1, sigma0, sigma1, peak[0], peak[1]])
        info.update(
            residual=r[:2].copy(),
            residual_full=r.copy(),
            detected=e0 or e1,
            residual_exceeds=exceeds,
            isolation=self.isolator.isolate(exceeds),
            first_detection_time=None if math.isnan(first) else first,
            joint_detection_times=self._joint_detection[0].copy(),
            diagnosis=diagnosis,
            contact_estimate=estimate,
            # Three fresh 2-vectors from one allocation: this runs every step.
            threshold=extra[0:2],
            residual_uncertainty=extra[2:4],
            residual_peak=extra[4:6],
        )
        return info
