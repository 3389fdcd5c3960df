"""What several test modules share: the env's documented info keys, loading a script."""

from __future__ import annotations

import importlib
from types import ModuleType

#: The info keys the env documents at reset and every step (its docstring's "Info").
ENV_INFO_KEYS = (
    "time",
    "q",
    "qd",
    "theta_c",
    "theta_c_ref",
    "y_tip",
    "u_commanded",
    "u_delivered",
    "tau_ext",
    "fault_active",
    "contact_active",
    "reward_tracking",
    "reward_effort",
)


def load_script(name: str) -> ModuleType:
    """The script ``scripts/<name>.py``, imported as installed: ``flexarm_gym.scripts.<name>``."""
    return importlib.import_module(f"flexarm_gym.scripts.{name}")
