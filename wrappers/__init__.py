"""Monitoring wrappers for Flexarm environments: the residual monitor and the state observer."""

from flexarm_gym.monitor.observer import FlexarmEKF
from flexarm_gym.wrappers.residual_monitor import (
    DIAGNOSIS_LABELS,
    ISOLATION_LABELS,
    ResidualMonitor,
)
from flexarm_gym.wrappers.state_observer import StateObserver

__all__ = ["DIAGNOSIS_LABELS", "ISOLATION_LABELS", "FlexarmEKF", "ResidualMonitor", "StateObserver"]
