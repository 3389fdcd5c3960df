# PPO hyperparameters of flexarm_gym.agents.experiments.train, keyed by flavour (Flexarm-v0-<flavour>),
# with run keys of that script (episode_duration, vector_env, ...): not a file the RL Zoo
# loads; that one is zoo/ppo.yml. A policy step is
# 20 ms (10 control periods of the PD inner loop), so gamma = 0.98 looks about 1 s ahead.
Flexarm-v0-blind: &ppo_defaults
  n_timesteps: 300000
  n_envs: 8
  episode_duration: 30.0
  # Training only: an episode whose clamped-angle error exceeds 2 rad ends (with the
  # termination penalty), so a diverging exploration episode cannot dominate the returns.
  env_kwargs: {max_tracking_error: 2.0}
  # Natively batched vector env through the SB3 adapter: PPO runs 3.3x faster on it than on 8 DummyVecEnv envs (measured).
  vector_env: true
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
  eval_freq: 50000
  checkpoint_freq: 50000

Flexarm-v0-fault_aware:
  <<: *ppo_defaults

Flexarm-v0-compensated:
  <<: *ppo_defaults

Flexarm-v0-compensated_fault_aware:
  <<: *ppo_defaults

Flexarm-v0-compensated_identified:
  <<: *ppo_defaults

Flexarm-v0-gated_identified:
  <<: *ppo_defaults

Flexarm-v0-gated_estimate:
  <<: *ppo_defaults

Flexarm-v0-compensated_estimate:
  <<: *ppo_defaults
