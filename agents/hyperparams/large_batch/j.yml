# Setting j: f with rollouts twice as long per env (64 envs x 64 steps, the same 4096 samples
# an iteration): GAE bootstraps from the value function after 64 policy steps (1.28 s)
# instead of 32, closer to the shipped ppo.yml's 500.
# Large-batch PPO tried for issue 25 (a setting of docs/guides/training.md): not shipped with
# the package; train with --hyperparams agents/hyperparams/large_batch/j.yml.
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
  n_envs: 64
  n_steps: 64
  batch_size: 1024
  n_epochs: 6
  learning_rate: lin_0.001
  clip_range: 0.2

Flexarm-v0-compensated_estimate:
  <<: *setting
