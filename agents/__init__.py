"""Controllers for Flexarm-v0.

The paper's PD baseline, its residual-compensating variant, and the two-rate wrapper that
puts a learned correction on top of the PD.
"""

from flexarm_gym.agents.pd import PDController, ResidualCompensatingPD
from flexarm_gym.agents.residual_policy import PDResidualAction

__all__ = ["PDController", "PDResidualAction", "ResidualCompensatingPD"]
