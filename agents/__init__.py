"""Controllers for Flexarm-v0: the paper's PD baseline (learned policies follow)."""

from agents.pd import PDController

__all__ = ["PDController"]
