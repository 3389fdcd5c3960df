"""Momentum-based residual monitor: detection and isolation of actuator faults and collisions.

The residual of Gaz, Cristofaro, De Luca, eq. (16),

    r(t) = Kr ( p(t) - p(0) - int_0^t (G u + beta + r) dtau ),   beta = S^T qd - K q - D qd,

obeys rdot = Kr (tau_F - r): a first-order filter of the extra generalized force tau_F that
the model does not explain. For an actuator fault its joint rows converge to the delivered
minus the commanded torque; for a contact, to the joint rows of J^T F. The monitor knows only
its nominal model, the measured state and the commanded torque, never the simulator's truth.

It runs at the sensor rate (every physics substep of the env, 1 ms by default) whatever the
policy's rate, in the sampled form of :mod:`flexarm_gym.monitor.residual` (exact for a torque held
over each sample interval). Everything is computed by the monitor core
:class:`flexarm_gym.monitor.core.MonitorCore` (one env here), which the vector env's monitor is
too; this wrapper only feeds it the env's samples and writes its info keys.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from flexarm_gym.dynamics.model import FlexarmModel
from flexarm_gym.monitor.core import (
    STATE_SOURCES,
    EstimateView,
    MonitorCore,
    MonitorSettings,
    SensitivityView,
)
from flexarm_gym.monitor.residual import DIAGNOSIS_LABELS, ISOLATION_LABELS
from flexarm_gym.wrappers._common import flexarm_base

__all__ = ["DIAGNOSIS_LABELS", "ISOLATION_LABELS", "STATE_SOURCES", "ResidualMonitor"]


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
      model's parameter uncertainty explains (:mod:`flexarm_gym.monitor.uncertainty`), at the end of
      the step, from its samples, and applied to all of them (zeros without ``uncertainty``
      and during the ``blanking`` window).
    * ``residual_peak`` (2,): the largest |r_i| over the step's sensor samples (N m), what a
      recorder at the control rate needs to see every sample's residual.
    * ``isolation``: the paper's rule, one of :data:`flexarm_gym.monitor.residual.ISOLATION_LABELS`.
    * ``first_detection_time``: time (s) of the first sample above threshold, a float, +inf
      until a detection; ``joint_detection_times`` (2,): the same per joint (+inf until
      detected). One dtype per key, equal to itself (NaN is not), as dataset recorders and
      gymnasium's determinism check need.
    * ``diagnosis``: from the complete residual, one of
      :data:`flexarm_gym.monitor.residual.DIAGNOSIS_LABELS`; tells a motor-2 fault from a contact on
      the forearm, which the joint residual cannot.
    * ``diagnosis`` becomes a sensor label (``sensor_theta_1``, ``sensor_theta_2``,
      ``sensor_y_tip``, ``sensor_theta_1_rate``, ``sensor_theta_2_rate``) once the sensor
      check (:mod:`flexarm_gym.monitor.sensor_check`) names a faulty sensor, for the rest of the
      episode; ``sensor_residual`` (3,) is that check's low-passed value per position sensor
      and ``sensor_detection_time`` when it named one (+inf until then); ``sensor_label_code``
      is the label as an int (its index in
      :data:`flexarm_gym.monitor.sensor_check.SENSOR_DIAGNOSIS_LABELS`, -1 for none).
      ``isolation`` keeps the paper's rule.
    * ``fault_estimate`` (with ``identification``): per joint, the fault's kind and size
      (see the argument).
    * ``observer_diverged``: True once the observer's filter (``state_source="observer"``)
      has diverged, a non-finite estimate (e.g. a motor running away behind a frozen
      encoder); the step that sees it ends the episode (terminated, with the env's
      ``termination_penalty``), as the vector env ends that env's episode. Always False with
      the measured state.
    * ``contact_estimate``: for ``diagnosis == "forearm_contact"``, a dict with ``link`` (2),
      ``position`` (estimated arc length, m) and ``force`` (least-squares world force, N);
      None otherwise.

    The labels are readable strings here; the vector env (``gym.make_vec("Flexarm-v0",
    monitor=...)``) reports the same keys of numeric dtypes only, ``isolation`` and
    ``diagnosis`` as the labels' codes (:data:`flexarm_gym.monitor.residual.ISOLATION_CODES`,
    :data:`flexarm_gym.monitor.residual.DIAGNOSIS_CODES`) and ``contact_estimate`` as arrays
    (``valid``, ``link``, ``position``, ``force``, NaN where none), so that gymnasium's vector
    wrappers such as ``NumpyToTorch`` take them.

    Detection times have the sensor resolution (``sim_dt``), not the policy's.

    Args:
        env: A Flexarm env (possibly wrapped) whose ``unwrapped`` exposes ``last_samples``.
        gain: Kr (1/s), the same for all rows; the residual's time constant is 1/Kr.
        threshold: r_th of eq. (22) (N m; the paper: 0.01), one for both joints or one per
            joint (2,), e.g. calibrated by :mod:`flexarm_gym.monitor.calibration`. With
            ``uncertainty`` it is the constant part of the threshold.
        model: The monitor's nominal model (default: the env's); another model makes a
            model-mismatch study. It must have the env's number of modes.
        observation: None, ``"residual"`` (append r_theta to the observation, for fault-aware
            policies), ``"residual_full"`` (append the complete residual) or
            ``"residual_identification"`` (append r_theta, then the identified effectiveness
            and added torque per joint, 1 and 0 until a detection; needs ``identification``)
            or ``"fault_estimate"`` (the identified effectiveness and added torque only).
        contact_grid_step: Arc-length step of the forearm contact search (m).
        min_contact_position: Contacts closer than this to joint 2 (m) are not told from a
            motor-2 fault: there the contact's signature tends to the fault's.
        contact_misfit_ratio: A forearm contact is diagnosed when its fit's relative misfit is
            below this fraction of the motor-2 fault's.
        state_source: ``"measured"`` (default): the full state the env measures, the paper's
            assumption. ``"observer"``: an extended Kalman filter
            (:class:`flexarm_gym.monitor.observer.FlexarmEKF`, on the monitor's model) estimates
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
            while its estimate converges) and of the controller. At most the longest
            episode (``MAX_EPISODE_SUBSTEPS`` substeps), beyond which it would never arm.
        uncertainty: None, or the relative std of the monitor's model constants (one number
            for all of :data:`flexarm_gym.monitor.uncertainty.UNCERTAIN_PARAMETERS`, or a dict per
            name): the threshold becomes state-dependent, ``threshold_i + uncertainty_scale *
            sigma_i(t)``, with sigma the residual that errors of that size explain now. Costs
            one more residual per uncertain constant (11 for the 2-mode model).
        uncertainty_scale: The factor on sigma (default 3), in [0, 100]
            (:data:`flexarm_gym.monitor.core.MAX_UNCERTAINTY_SCALE`).
        sensor_threshold: Threshold of the sensor check
            (:class:`flexarm_gym.monitor.sensor_check.SensorCheck`) on its low-passed kinematic
            residual (rad/s): default 0.01 with the measured state; with the observer 0.3,
            or 6 stds of what the filter's assumed sensor noise makes of the check if more;
            at most 1000 (:data:`flexarm_gym.monitor.core.MAX_SENSOR_THRESHOLD`).
        identification: None or False (default: off, no cost), True, or a dict of
            :data:`flexarm_gym.monitor.identification.IDENTIFICATION_OPTIONS` (``memory``,
            ``effectiveness_tolerance``, ``bias_tolerance``, ``min_confidence``,
            ``initial_covariance``): once a joint's residual crosses its threshold, estimate
            its actuator's fault online (:mod:`flexarm_gym.monitor.identification`) and add
            ``fault_estimate`` to info: a dict of (2,) arrays, one entry per joint,
            ``kind`` (str, one of :data:`flexarm_gym.monitor.identification.FAULT_ESTIMATE_KINDS`),
            ``effectiveness``, ``bias`` (N m), ``drift_rate`` (N m/s) and ``confidence``
            (in [0, 1]); the healthy actuator (``"none"``, 1, 0, 0, 0) until the joint is
            detected. Works with either ``state_source``.
        friction: None (default), or the nominal joint friction the residual's momentum
            balance subtracts: a dict as the env's ``joint_friction`` (the same law,
            :class:`flexarm_gym.dynamics.plant_realism.JointFriction`), evaluated at the
            measured or estimated joint rates; e.g. identified from fault-free data by
            :class:`flexarm_gym.monitor.friction_fit.FrictionFit`.
        actuator_bandwidth: None (default), or the nominal actuator's first-order lag
            omega_a (rad/s, one or two numbers): the commanded torque goes through it (the
            env's discrete lag) before the filter and the residual use it.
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
        sensor_threshold: float | None = None,
        identification: bool | dict[str, Any] | None = None,
        friction: dict[str, Any] | None = None,
        actuator_bandwidth: float | tuple[float, float] | None = None,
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
            sensor_threshold=sensor_threshold,
            identification=identification,
            friction=friction,
            actuator_bandwidth=actuator_bandwidth,
        )
        gym.Wrapper.__init__(self, env)
        base = flexarm_base(env, "ResidualMonitor")
        options = {
            "gain": gain,
            "threshold": threshold,
            "model": model,
            "observation": observation,
            "contact_grid_step": contact_grid_step,
            "min_contact_position": min_contact_position,
            "contact_misfit_ratio": contact_misfit_ratio,
            "state_source": state_source,
            "observer": observer,
            "blanking": blanking,
            "uncertainty": uncertainty,
            "uncertainty_scale": uncertainty_scale,
            "sensor_threshold": sensor_threshold,
            "identification": identification,
            "friction": friction,
            "actuator_bandwidth": actuator_bandwidth,
        }
        #: The validated options (:class:`flexarm_gym.monitor.core.MonitorSettings`).
        self.settings = settings = MonitorSettings.create(base.model, base.sim_dt, options)
        #: The monitor core, one env.
        self.core = MonitorCore(settings, 1)
        self.model = settings.model
        self.gain = settings.gain
        #: The threshold as given (one number or two); :attr:`thresholds` per joint.
        self.threshold = settings.threshold
        self.thresholds = settings.thresholds
        self.blanking = settings.blanking
        self.uncertainty_scale = settings.uncertainty_scale
        self.uncertainty = settings.uncertainty
        self.observation = settings.observation
        self.state_source = settings.state_source
        self.isolator = settings.isolator
        #: sigma(t)'s parts, read live (labels, per-constant sensitivities, sigma), or None.
        self.envelope = None if settings.uncertainty is None else SensitivityView(self.core, 0)
        #: The filter's estimate (a read-only view, as FlexarmEKF reads), or None.
        self.observer = EstimateView(self.core, 0) if settings.ekf is not None else None
        if settings.observation is not None:
            extra = settings.observation_size
            low = np.concatenate([env.observation_space.low, np.full(extra, -1e3, np.float32)])
            high = np.concatenate([env.observation_space.high, np.full(extra, 1e3, np.float32)])
            self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self._dt = float(base.sim_dt)
        self._all = np.ones(1, dtype=bool)
        self._base = base
        self._started = False

    @property
    def residual_full(self) -> np.ndarray:
        """The complete residual now (a copy), (2+n,)."""
        return self.core.R[0, 0].copy()

    # ------------------------------------------------------------------ gymnasium API

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset the env and the residual; p(0) is taken from the first measurement."""
        obs, info = self.env.reset(seed=seed, options=options)
        # p(0) is implicit: every step's first sample is the previous step's last, and the
        # first step's is the state at reset.
        samples = self.env.unwrapped.last_samples
        self.core.reset(self._all, samples.q[-1:], samples.outputs[-1:])
        self._started = True
        return self._observe(obs), self._annotate(info)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Step the env and update the residual at every sensor sample of the step."""
        if not self._started:
            raise gym.error.ResetNeeded("call reset() before step()")
        obs, reward, terminated, truncated, info = self.env.step(action)
        core = self.core
        core.update_from_env(self._base)
        if core.nz and not terminated and core.diverged[0]:
            # The filter diverged: the episode ends here, as the vector env ends it.
            terminated = True
            reward -= self._base.termination_penalty
        if self.observation is not None:
            obs = self._observe(obs)
        return obs, reward, terminated, truncated, core.info(0, info)

    # ------------------------------------------------------------------ outputs

    def _observe(self, obs: np.ndarray) -> np.ndarray:
        if self.observation is None:
            return obs
        extra = self.core.observation()[0]
        return np.concatenate([obs, extra]).astype(np.float32)

    def _annotate(self, info: dict[str, Any]) -> dict[str, Any]:
        return self.core.info(0, info)
