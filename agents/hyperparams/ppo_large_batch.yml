# Large-batch PPO for flexarm_gym.agents.experiments.train (same keys and run keys as ppo.yml):
#   --hyperparams agents/hyperparams/ppo_large_batch.yml
# What it trades: more envs stepped together (one vector-env step and one policy forward per
# 128 env steps instead of 8) and fewer, larger gradient steps per rollout (4 epochs of
# 2048-step minibatches instead of 10 of 250: about 20 times fewer optimizer steps per 1M
# policy steps), for a 1M-step run about 7 times faster (python -m
# flexarm_gym.scripts.train_benchmark measures it). Fewer optimizer steps learn less per
# sample, which the larger learning rate makes up only in part: at 1M steps its policy is
# worse than the shipped ones (docs/guides/training.md has the comparison).
Flexarm-v0-blind: &ppo_large_batch
  n_timesteps: 1000000
  n_envs: 128
  episode_duration: 30.0
  # As ppo.yml: an exploration episode past 2 rad of error ends (with the termination penalty).
  env_kwargs: {max_tracking_error: 2.0}
  vector_env: true
  policy: MlpPolicy
  # One thread: a second one made training several times slower beside other work on this
  # shared 2-core machine (measured with the benchmark, torch_threads=2).
  torch_threads: 1
  learning_rate: 0.001
  n_steps: 64
  batch_size: 2048
  n_epochs: 4
  gamma: 0.98
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs: {net_arch: [64, 64], log_std_init: -2.0}
  # The evaluation's 3 episodes side by side (3 envs, one policy forward per step for all
  # three, other scenario draws than ppo.yml's one env) every 100k steps instead of 50k: the
  # best model is picked among 10 evaluations instead of 20, for a fourth of their time.
  eval_envs: 3
  eval_freq: 100000
  checkpoint_freq: 100000

Flexarm-v0-fault_aware:
  <<: *ppo_large_batch

Flexarm-v0-compensated:
  <<: *ppo_large_batch

Flexarm-v0-compensated_fault_aware:
  <<: *ppo_large_batch

Flexarm-v0-compensated_identified:
  <<: *ppo_large_batch

Flexarm-v0-gated_identified:
  <<: *ppo_large_batch

Flexarm-v0-gated_estimate:
  <<: *ppo_large_batch

Flexarm-v0-compensated_estimate:
  <<: *ppo_large_batch
