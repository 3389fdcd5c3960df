# PPO hyperparameters for RL Baselines3 Zoo (rl_zoo3), keyed by the env id as the Zoo reads
# them; shipped as package data. Train with (README, "Integrations"):
#
#   python -m rl_zoo3.train --algo ppo --env Flexarm-v0 --gym-packages flexarm_gym \
#       --conf-file "$(python -m flexarm_gym.agents.experiments.zoo ppo)"
#
# The env stack is that of flexarm_gym.agents.experiments.train's fault_aware flavour: Flexarm-v0, the
# residual monitor (its joint residual appended to the observation) and the two-rate PD
# wrapper (the policy adds a correction every 20 ms to the PD running every 2 ms), so
# gamma = 0.98 looks about 1 s ahead. Every other key reaches PPO as it is: the algorithm's
# values are those of Flexarm-v0-fault_aware in ../ppo.yml (a test holds the two equal). The
# Zoo steps 8 single envs (DummyVecEnv); flexarm_gym.agents.experiments.train runs the same PPO on the
# batched vector env instead.
Flexarm-v0:
  n_timesteps: 300000
  n_envs: 8
  # Training only: an episode whose clamped-angle error exceeds 2 rad ends (with the
  # termination penalty), so a diverging exploration episode cannot dominate the returns.
  env_kwargs: {max_tracking_error: 2.0}
  env_wrapper:
    - flexarm_gym.wrappers.ResidualMonitor: {observation: residual}
    - flexarm_gym.agents.PDResidualAction: {inner_steps: 10, correction_limit: [15.0, 10.0]}
  policy: MlpPolicy
  learning_rate: 0.0003
  n_steps: 500
  batch_size: 250
  n_epochs: 10
  gamma: 0.98
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs: {net_arch: [64, 64], log_std_init: -2.0}
