"""Learned policies: the env stack they train and run in, and the shipped-policy format.

A learned policy acts every ``inner_steps`` control periods (20 ms by default) and adds a
correction torque to a PD law that runs at the env's 2 ms control period
(:class:`flexarm_gym.agents.PDResidualAction`). The flavour (:data:`FLAVOUR_SPECS`) says what
the policy sees and what the inner law is:

* ``blind``: the paper's PD; the observation is Flexarm-v0's (tracking error, reference,
  modal state);
* ``fault_aware``: the paper's PD; the observation is extended by the monitor's joint
  residual r_theta;
* ``compensated``: the residual-compensating PD, u = u_PD - r + correction, with r fed back
  at every control period (residual RL on top of ``comp_pd``); the observation is
  Flexarm-v0's;
* ``compensated_fault_aware``: the residual-compensating PD, and r_theta in the observation;
* ``compensated_identified``: the residual-compensating PD, and in the observation r_theta
  and the fault identification's estimates per joint (effectiveness, added torque): what the
  fault does, not only how large the residual is.
* ``gated_identified``: as ``compensated_identified``, but the compensation is gated by the
  identification: no residual of a joint identified as stuck or lost is fed back (feeding it
  back only winds the command up, and the wound-up command jolts the joint when the motor
  recovers);
* ``compensated_estimate``: the (ungated) residual-compensating PD, and in the observation
  only the identification's estimates (effectiveness and added torque per joint);
* ``gated_estimate``: the gated compensation, and in the observation only the
  identification's estimates (effectiveness and added torque per joint, bounded and the same
  whatever the compensation does to r), not r_theta.

All but ``blind`` use the residual; the ablation of the comparison tells which use (the inner
compensation, the observation, the identified fault) makes the difference. Every flavour runs
with the :class:`flexarm_gym.wrappers.ResidualMonitor` attached (at the sensor rate), so the
comparison reads detections from every closed loop alike.

A shipped policy is a folder with ``model.zip`` (the SB3 model) and ``config.json``::

    {"name": ..., "algo": "sac" | "ppo", "flavour": "blind" | "fault_aware" | ...,
     "inner_steps": 10, "correction_limit": [15.0, 10.0], "training": {...}}

where ``training`` records how it was trained (command, timesteps, seed, wall time).
"""

from __future__ import annotations

import functools
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import flexarm_gym  # noqa: F401  (registers Flexarm-v0)
from flexarm_gym.agents.residual_policy import PDResidualAction, ShieldedVectorEnv, ShieldSettings
from flexarm_gym.envs.vector_env import FlexarmVectorEnv
from flexarm_gym.sim.control import DEFAULT_CORRECTION_LIMIT, DEFAULT_INNER_STEPS
from flexarm_gym.wrappers import ResidualMonitor


@dataclass(frozen=True)
class FlavourSpec:
    """What a flavour's policy observes and which inner law it corrects.

    Attributes:
        observation: The monitor's ``observation`` option (None: the env's observation).
        compensation: The two-rate loop's residual feedback (0: the paper's PD, 1: the
            residual-compensating PD).
        identification: Run the monitor's fault identification.
        gated: Gate the compensation by the identification (see
            :class:`flexarm_gym.sim.control.TwoRateLoop`); the identification then runs too.
    """

    observation: str | None
    compensation: float
    identification: bool = False
    gated: bool = False

    @property
    def monitor_options(self) -> dict[str, Any]:
        """The monitor's options of the flavour, for ResidualMonitor and the vector env alike."""
        return {
            "observation": self.observation,
            "identification": True if self.identification or self.gated else None,
        }

    def inner_pd(
        self,
        inner_steps: int = DEFAULT_INNER_STEPS,
        correction_limit: Sequence[float] = DEFAULT_CORRECTION_LIMIT,
    ) -> dict[str, Any]:
        """The flavour's two-rate loop as the vector env's ``inner_pd`` dict.

        The dict is also the keyword arguments of :class:`flexarm_gym.agents.PDResidualAction`.
        One home for the loop of the training vector env, the evaluation's vector env and
        :func:`make_policy_env`: the flavour's compensation and gate.
        """
        return {
            "inner_steps": inner_steps,
            "correction_limit": tuple(correction_limit),
            "compensation": self.compensation,
            "gated": self.gated,
        }

    @property
    def uses_residual(self) -> bool:
        """Whether the closed loop reads the monitor's residual at all."""
        return self.observation is not None or self.compensation > 0


#: The flavours of learned policy (see the module docstring).
FLAVOUR_SPECS: dict[str, FlavourSpec] = {
    "blind": FlavourSpec(None, 0.0),
    "fault_aware": FlavourSpec("residual", 0.0),
    "compensated": FlavourSpec(None, 1.0),
    "compensated_fault_aware": FlavourSpec("residual", 1.0),
    "compensated_identified": FlavourSpec("residual_identification", 1.0, identification=True),
    "gated_identified": FlavourSpec(
        "residual_identification", 1.0, identification=True, gated=True
    ),
    "compensated_estimate": FlavourSpec("fault_estimate", 1.0, identification=True),
    "gated_estimate": FlavourSpec("fault_estimate", 1.0, identification=True, gated=True),
}
FLAVOURS = tuple(FLAVOUR_SPECS)
ALGOS = ("sac", "ppo")
#: Folder of the shipped policies.
POLICY_DIR = Path(__file__).resolve().parent / "policies"


def make_policy_env(
    flavour: str,
    scenario: Any = None,
    inner_steps: int = DEFAULT_INNER_STEPS,
    correction_limit: tuple[float, float] = DEFAULT_CORRECTION_LIMIT,
    wrap_monitor: Callable[[gym.Env], gym.Env] | None = None,
    shield: Any = None,
    **env_kwargs: Any,
) -> gym.Env:
    """Flexarm-v0 -> ResidualMonitor -> PDResidualAction, for one flavour.

    Args:
        flavour: One of :data:`FLAVOURS`.
        scenario: Any scenario spec Flexarm-v0 takes (``"random"`` for training).
        inner_steps: Control periods per policy step.
        correction_limit: Largest correction per joint (N m).
        wrap_monitor: Applied to the monitored env before PDResidualAction goes on top: a
            wrapper placed there (e.g. a recorder) sees every control period, not only the
            policy steps.
        shield: The supervisor of the correction (:class:`ShieldSettings` or a spec its
            ``from_args`` takes; None: none). One that reads the fault identification turns
            the monitor's on (it only reads the residual: the flavour's observation and
            closed loop are unchanged).
        **env_kwargs: Further Flexarm-v0 arguments (duration, ...).

    Returns:
        The wrapped env.
    """
    if flavour not in FLAVOURS:
        raise ValueError(f"flavour must be one of {FLAVOURS}, got {flavour!r}")
    spec = FLAVOUR_SPECS[flavour]
    shield = ShieldSettings.from_args(shield)
    env = gym.make("Flexarm-v0", scenario=scenario, **env_kwargs)
    env = ResidualMonitor(env, **_monitor_options(spec, shield))
    if wrap_monitor is not None:
        env = wrap_monitor(env)
    # The same settings as the vector env's inner_pd loop (FlavourSpec.inner_pd).
    return PDResidualAction(env, **spec.inner_pd(inner_steps, correction_limit), shield=shield)


def _monitor_options(spec: FlavourSpec, shield: ShieldSettings | None) -> dict[str, Any]:
    """The flavour's monitor options, with the identification a shield reads turned on."""
    options = spec.monitor_options
    if shield is not None and shield.reads_identification and options["identification"] is None:
        options = {**options, "identification": True}
    return options


def make_policy_vector_env(
    flavour: str,
    scenarios: Sequence[Any],
    inner_steps: int = DEFAULT_INNER_STEPS,
    correction_limit: tuple[float, float] = DEFAULT_CORRECTION_LIMIT,
    shield: Any = None,
    **env_kwargs: Any,
) -> FlexarmVectorEnv | ShieldedVectorEnv:
    """The batched :func:`make_policy_env`: one env per scenario, the same closed loop.

    The vector env's monitor has the flavour's options (:attr:`FlavourSpec.monitor_options`)
    and its two-rate ``inner_pd`` loop the flavour's compensation, so env i computes what
    ``make_policy_env(flavour, scenarios[i], ...)`` does.

    Args:
        flavour: One of :data:`FLAVOURS`.
        scenarios: One scenario spec per env.
        inner_steps: Control periods per policy step.
        correction_limit: Largest correction per joint (N m).
        shield: As for :func:`make_policy_env`: the vector env is then wrapped in
            :class:`ShieldedVectorEnv` (its ``unwrapped`` is the vector env).
        **env_kwargs: Further :class:`flexarm_gym.envs.vector_env.FlexarmVectorEnv` arguments
            (duration, ``metrics``, ...).

    Returns:
        The vector env.
    """
    if flavour not in FLAVOURS:
        raise ValueError(f"flavour must be one of {FLAVOURS}, got {flavour!r}")
    spec = FLAVOUR_SPECS[flavour]
    shield = ShieldSettings.from_args(shield)
    scenarios = list(scenarios)
    envs = FlexarmVectorEnv(
        num_envs=len(scenarios), scenario=scenarios, monitor=_monitor_options(spec, shield),
        inner_pd=spec.inner_pd(inner_steps, correction_limit), **env_kwargs,
    )  # fmt: skip
    return envs if shield is None else ShieldedVectorEnv(envs, shield)


class RowPolicy:
    """A loaded SB3 model acting on a batch of observations row by row, as ``predict`` would.

    A forward pass over a batch of rows rounds differently from the same rows one at a time
    (the matrix products block differently), so ``model.predict(batch)`` is not
    ``model.predict(row)`` for each row to the last bit. This runs the policy's own modules on
    each row as a batch of one, with what ``predict`` does around them (eval mode, no
    gradients, the same float32 tensor, clipping or the squashed policy's rescaling), and
    skips ``predict``'s per-call checks: each row's action is bit for bit
    ``model.predict(row, deterministic=True)[0]`` (the tests check it).

    Args:
        model: A loaded SB3 model (PPO, SAC) with a Box action space.
    """

    def __init__(self, model: Any) -> None:
        import torch
        from gymnasium import spaces

        policy = model.policy
        if not isinstance(policy.action_space, spaces.Box):
            raise ValueError(f"RowPolicy needs a Box action space, got {policy.action_space}")
        policy.set_training_mode(False)
        self.policy = policy
        self._torch = torch
        self._low = policy.action_space.low
        self._high = policy.action_space.high
        self._forward = _deterministic_forward(policy)

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """SB3-style: the deterministic actions (n, action_dim) of observations (n, obs_dim)."""
        if not deterministic:
            raise ValueError("RowPolicy acts deterministically only (deterministic=True)")
        torch = self._torch
        obs = np.asarray(observation)
        if obs.ndim != 2:
            raise ValueError(f"RowPolicy acts on a batch (n, obs_dim), got shape {obs.shape}")
        x = torch.as_tensor(obs).float()
        forward = self._forward
        with torch.no_grad():
            actions = torch.cat([forward(x[i : i + 1]) for i in range(len(obs))]).numpy()
        if self.policy.squash_output:
            return self.policy.unscale_action(actions), state
        return np.clip(actions, self._low, self._high), state


def _deterministic_forward(policy: Any) -> Callable[[Any], Any]:
    """The policy's deterministic action before clipping, as its ``_predict`` computes it.

    The plain MLP policies (a flatten extractor, no state-dependent noise) as a chain of
    their own layers (the module calls are most of the cost of a batch of one); any other
    policy through its ``_predict``.
    """
    import torch
    from stable_baselines3.common.distributions import DiagGaussianDistribution
    from stable_baselines3.common.torch_layers import FlattenExtractor

    if getattr(policy, "use_sde", False):
        return lambda x: policy._predict(x, deterministic=True)
    actor = getattr(policy, "actor", None)
    if actor is not None and hasattr(actor, "latent_pi") and hasattr(actor, "mu"):
        # SAC: tanh(mu(latent_pi(features))), the squashed Gaussian's mode.
        extractor, modules, squash = actor.features_extractor, [actor.latent_pi, actor.mu], True
    elif hasattr(policy, "mlp_extractor") and isinstance(
        getattr(policy, "action_dist", None), DiagGaussianDistribution
    ):
        # PPO: action_net(policy_net(features)), the Gaussian's mode.
        extractor = policy.pi_features_extractor
        modules, squash = [policy.mlp_extractor.policy_net, policy.action_net], False
    else:
        return lambda x: policy._predict(x, deterministic=True)
    if not isinstance(extractor, FlattenExtractor):
        return lambda x: policy._predict(x, deterministic=True)

    def leaves(module: Any) -> list[Any]:
        if isinstance(module, torch.nn.Sequential):
            return [leaf for child in module for leaf in leaves(child)]
        return [module]

    layers: list[Callable[[Any], Any]] = []
    for module in modules:
        for layer in leaves(module):
            if isinstance(layer, torch.nn.Linear):
                layers.append(functools.partial(torch.nn.functional.linear, weight=layer.weight,
                                                bias=layer.bias))  # fmt: skip
            elif isinstance(layer, torch.nn.Tanh):
                layers.append(torch.tanh)
            elif isinstance(layer, torch.nn.ReLU):
                layers.append(torch.relu)
            else:
                layers.append(layer)
    if squash:
        layers.append(torch.tanh)

    def forward(x: Any) -> Any:
        for layer in layers:
            x = layer(x)
        return x

    return forward


def load_config(policy_dir: str | Path) -> dict[str, Any]:
    """The validated ``config.json`` of a shipped policy folder."""
    path = Path(policy_dir) / "config.json"
    if not path.is_file():
        raise ValueError(f"no config.json in policy folder {str(policy_dir)!r}")
    config = json.loads(path.read_text())
    for key in ("name", "algo", "flavour"):
        if key not in config:
            raise ValueError(f"{path}: missing {key!r}")
    if config["algo"] not in ALGOS:
        raise ValueError(f"{path}: algo must be one of {ALGOS}, got {config['algo']!r}")
    if config["flavour"] not in FLAVOURS:
        raise ValueError(f"{path}: flavour must be one of {FLAVOURS}, got {config['flavour']!r}")
    config.setdefault("inner_steps", DEFAULT_INNER_STEPS)
    config.setdefault("correction_limit", list(DEFAULT_CORRECTION_LIMIT))
    return config


def load_policy(policy_dir: str | Path) -> tuple[Any, dict[str, Any]]:
    """Load a shipped policy: the SB3 model (on the CPU) and its config."""
    from stable_baselines3 import PPO, SAC

    config = load_config(policy_dir)
    model_path = Path(policy_dir) / "model.zip"
    if not model_path.is_file():
        raise ValueError(f"no model.zip in policy folder {str(policy_dir)!r}")
    cls = {"sac": SAC, "ppo": PPO}[config["algo"]]
    return cls.load(model_path, device="cpu"), config


def shipped_policies() -> list[Path]:
    """Folders of the policies shipped in the repo, sorted by name."""
    if not POLICY_DIR.is_dir():
        return []
    return sorted(p for p in POLICY_DIR.iterdir() if (p / "config.json").is_file())


def policy_record(policy_dir: str | Path) -> dict[str, Any]:
    """How a shipped policy was trained, from its ``config.json``.

    Returns:
        ``name``, ``method``, ``algo``, ``flavour``, ``seed``, ``timesteps``, ``wall_time_s``,
        ``command`` and ``commit`` (the git commit it was trained with, with ``+dirty`` when
        the checkout had local changes; None when not recorded).
    """
    config = load_config(policy_dir)
    training = config.get("training", {})
    git = training.get("git") or {}
    commit = git.get("commit")
    if commit is not None and git.get("dirty"):
        commit += "+dirty"
    return {
        "name": config["name"],
        "method": config.get("method", config["name"]),
        "algo": config["algo"],
        "flavour": config["flavour"],
        "seed": training.get("seed"),
        "timesteps": training.get("timesteps"),
        "wall_time_s": training.get("wall_time_s"),
        "command": training.get("command"),
        "commit": commit,
    }
