"""Controllers for Flexarm-v0.

The paper's PD baseline, its residual-compensating variant, and the two-rate wrapper that
puts a learned correction on top of the PD.
"""

from agents.pd import PDController, ResidualCompensatingPD
from agents.residual_policy import PDResidualAction

__all__ = ["PDController", "PDResidualAction", "ResidualCompensatingPD"]
