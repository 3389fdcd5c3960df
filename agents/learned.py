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

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym

import flexarm_gym  # noqa: F401  (registers Flexarm-v0)
from flexarm_gym.agents.residual_policy import PDResidualAction
from flexarm_gym.control import DEFAULT_CORRECTION_LIMIT, DEFAULT_INNER_STEPS
from flexarm_gym.wrappers import ResidualMonitor


@dataclass(frozen=True)
class FlavourSpec:
    """What a flavour's policy observes and which inner law it corrects.

    Attributes:
        observation: The monitor's ``observation`` option (None: the env's observation).
        compensation: The two-rate loop's residual feedback (0: the paper's PD, 1: the
            residual-compensating PD).
        identification: Run the monitor's fault identification (its estimates are then
            in the observation).
    """

    observation: str | None
    compensation: float
    identification: bool = False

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
        **env_kwargs: Further Flexarm-v0 arguments (duration, ...).

    Returns:
        The wrapped env.
    """
    if flavour not in FLAVOURS:
        raise ValueError(f"flavour must be one of {FLAVOURS}, got {flavour!r}")
    spec = FLAVOUR_SPECS[flavour]
    env = gym.make("Flexarm-v0", scenario=scenario, **env_kwargs)
    env = ResidualMonitor(
        env, observation=spec.observation, identification=True if spec.identification else None
    )
    if wrap_monitor is not None:
        env = wrap_monitor(env)
    return PDResidualAction(
        env,
        inner_steps=inner_steps,
        correction_limit=correction_limit,
        compensation=spec.compensation,
    )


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
