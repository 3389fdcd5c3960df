"""Controllers for Flexarm-v0, and the closed loops that run them.

The paper's PD baseline, its residual-compensating variant, and the two-rate wrapper that
puts a learned correction on top of the PD; the project's one episode runner
(:func:`run_episode`), its trace recorder and its job runner (:func:`run_jobs`), from
:mod:`flexarm_gym.agents.rollout`. Built on them: the comparison
(:mod:`flexarm_gym.agents.evaluation`), the case studies (:mod:`flexarm_gym.agents.case_studies`)
and the calibration's episodes (:mod:`flexarm_gym.agents.calibration`).
"""

from flexarm_gym.agents.pd import PDController, ResidualCompensatingPD
from flexarm_gym.agents.residual_policy import PDResidualAction
from flexarm_gym.agents.rollout import Episode, TraceRecorder, run_episode, run_jobs

__all__ = [
    "Episode",
    "PDController",
    "PDResidualAction",
    "ResidualCompensatingPD",
    "TraceRecorder",
    "run_episode",
    "run_jobs",
]
