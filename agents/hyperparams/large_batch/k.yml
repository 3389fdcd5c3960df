# Setting k: g's 10 epochs with PPO's early stop at an approximate KL of 0.03 (SB3 stops an
# iteration's epochs once the KL exceeds 1.5 x target_kl = 0.03): g moved the policy too far
# per iteration; this takes the 10 epochs only where the policy moves little.
# Large-batch PPO tried for issue 25 (a setting of docs/guides/training.md): not shipped with
# the package; train with --hyperparams agents/hyperparams/large_batch/k.yml.
Flexarm-v0-blind: &setting
  n_timesteps: 1000000
  episode_duration: 30.0
  env_kwargs: {max_tracking_error: 2.0}
  vector_env: true
  policy: MlpPolicy
  torch_threads: 1
  gamma: 0.98
  gae_lambda: 0.95
  ent_coef: 0.0
  policy_kwargs: {net_arch: [64, 64], log_std_init: -2.0}
  eval_envs: 16
  eval_episodes: 16
  eval_same_scenarios: true
  eval_freq: 200000
  checkpoint_freq: 200000
  n_envs: 128
  n_steps: 32
  batch_size: 1024
  n_epochs: 10
  target_kl: 0.02
  learning_rate: lin_0.001
  clip_range: 0.2

Flexarm-v0-compensated_estimate:
  <<: *setting
