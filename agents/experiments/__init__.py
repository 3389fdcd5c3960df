"""Experiments built on the controllers: episodes, comparisons, training, studies, datasets.

:mod:`~flexarm_gym.agents.experiments.rollout` is the one episode runner and job runner;
:mod:`~flexarm_gym.agents.experiments.evaluation` the comparison of controllers under faults,
:mod:`~flexarm_gym.agents.experiments.protocol` its evaluation protocol (rliable);
:mod:`~flexarm_gym.agents.experiments.train` trains the learned policies;
:mod:`~flexarm_gym.agents.experiments.case_studies`, ``calibration_study``,
``diagnosis_study`` and ``terminations`` are the studies behind the scripts;
:mod:`~flexarm_gym.agents.experiments.datasets` records Minari datasets, and
:mod:`~flexarm_gym.agents.experiments.outputs` writes every output folder atomically with its
manifest. It may import the controllers of :mod:`flexarm_gym.agents`; their modules never
import it (only the package's ``__init__`` re-exports the episode runner).
"""
