"""What several test modules share: the env's documented info keys, loading a script."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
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

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


def load_script(name: str) -> ModuleType:
    """Import ``scripts/<name>.py`` as the module ``name`` (once per test session)."""
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, SCRIPTS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module
