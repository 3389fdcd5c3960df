"""Monitoring wrappers for Flexarm environments: the residual monitor and the state observer."""

from flexarm_gym.observer import FlexarmEKF
from wrappers.residual_monitor import DIAGNOSIS_LABELS, ISOLATION_LABELS, ResidualMonitor
from wrappers.state_observer import StateObserver

__all__ = ["DIAGNOSIS_LABELS", "ISOLATION_LABELS", "FlexarmEKF", "ResidualMonitor", "StateObserver"]
