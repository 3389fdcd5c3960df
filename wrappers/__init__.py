"""Monitoring wrappers for Flexarm environments."""

from wrappers.residual_monitor import DIAGNOSIS_LABELS, ISOLATION_LABELS, ResidualMonitor

__all__ = ["DIAGNOSIS_LABELS", "ISOLATION_LABELS", "ResidualMonitor"]
