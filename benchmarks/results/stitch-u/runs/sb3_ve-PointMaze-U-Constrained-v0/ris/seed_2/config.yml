sb3_ve/PointMaze-U-Constrained-v0:
  batch_size: 128
  buffer_size: 1000000
  ent_coef: 0.0
  gamma: 0.99
  imitation_coef: 0.1
  kl_estimator: reverse_mixture
  learning_rate: 0.001
  learning_starts: 1000
  monitor_kwargs: dict(info_keywords=('is_success',))
  n_subgoal_candidates: 1
  n_subgoal_samples: 10
  n_timesteps: 40000
  policy: MultiInputPolicy
  policy_kwargs:
    net_arch:
    - 128
    - 128
  replay_buffer_class: VirtualExperienceReplayBuffer
  replay_buffer_kwargs:
    virtual_fraction: 0.4
    virtual_goal_selection: uniform
  subgoal_baseline: mean
  subgoal_batch_size: null
  subgoal_candidates: random
  subgoal_distribution: laplace
  subgoal_learning_rate: 0.0001
  subgoal_net_arch:
  - 128
  - 128
  subgoal_temperature: 0.1
  subgoal_train_freq: 1
  subgoal_weighting: softmax
  tau: 0.02
