# SAC hyperparameters of flexarm_gym.agents.experiments.train, keyed by flavour (Flexarm-v0-<flavour>),
# with run keys of that script (episode_duration, vector_env, ...): not a file the RL Zoo
# loads. A policy step is
# 20 ms (10 control periods of the PD inner loop), so gamma = 0.98 looks about 1 s ahead.
Flexarm-v0-blind: &sac_defaults
  n_timesteps: 60000
  n_envs: 1
  episode_duration: 30.0
  # Training only: an episode whose clamped-angle error exceeds 2 rad ends (with the
  # termination penalty), so a diverging exploration episode cannot dominate the returns.
  env_kwargs: {max_tracking_error: 2.0}
  # Natively batched vector env through the SB3 adapter: SAC (1 env) is bound by its gradient steps: the batched env gains nothing (measured).
  vector_env: false
  policy: MlpPolicy
  learning_rate: 0.0003
  buffer_size: 200000
  batch_size: 256
  gamma: 0.98
  tau: 0.02
  train_freq: 1
  gradient_steps: 1
  learning_starts: 1000
  ent_coef: auto
  policy_kwargs: {net_arch: [64, 64]}
  eval_freq: 15000
  checkpoint_freq: 15000

Flexarm-v0-fault_aware:
  <<: *sac_defaults

Flexarm-v0-compensated:
  <<: *sac_defaults

Flexarm-v0-compensated_fault_aware:
  <<: *sac_defaults

Flexarm-v0-compensated_identified:
  <<: *sac_defaults

Flexarm-v0-gated_identified:
  <<: *sac_defaults

Flexarm-v0-gated_estimate:
  <<: *sac_defaults

Flexarm-v0-compensated_estimate:
  <<: *sac_defaults
