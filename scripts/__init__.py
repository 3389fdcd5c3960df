"""The project's command-line programs, installed as ``flexarm_gym.scripts``.

Each module is a console script (``flexarm-compare``, ``flexarm-case-studies``,
``flexarm-calibrate``, ``flexarm-benchmark``, ``flexarm-demo``, ``flexarm-dataset``,
``flexarm-video``) and runs as
``python -m flexarm_gym.scripts.<name>`` too. The top of the layers: scripts import the
core, the wrappers and the agents; nothing imports a script.
"""
