"""Controllers for Flexarm-v0, and the closed loops that run them.

The paper's PD baseline, its residual-compensating variant, and the two-rate wrapper that
puts a learned correction on top of the PD; the project's one episode runner
(:func:`run_episode`), its trace recorder and its job runner (:func:`run_jobs`), from
:mod:`flexarm_gym.agents.experiments.rollout`. Built on them: the comparison
(:mod:`flexarm_gym.agents.experiments.evaluation`), the case studies
(:mod:`flexarm_gym.agents.experiments.case_studies`) and the calibration's episodes
(:mod:`flexarm_gym.agents.experiments.calibration_study`).
"""

from flexarm_gym.agents.experiments.rollout import Episode, TraceRecorder, run_episode, run_jobs
from flexarm_gym.agents.pd import PDController, ResidualCompensatingPD
from flexarm_gym.agents.residual_policy import PDResidualAction

__all__ = [
    "Episode",
    "PDController",
    "PDResidualAction",
    "ResidualCompensatingPD",
    "TraceRecorder",
    "run_episode",
    "run_jobs",
]
