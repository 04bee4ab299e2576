sb3_ve/PointMaze-Giant-v1:
  batch_size: 128
  buffer_size: 1000000
  gamma: 0.99
  learning_rate: 0.001
  learning_starts: 2000
  monitor_kwargs: dict(info_keywords=('is_success',))
  n_timesteps: 150000
  policy: MultiInputPolicy
  policy_kwargs:
    net_arch:
    - 128
    - 128
  replay_buffer_class: HerReplayBuffer
  replay_buffer_kwargs:
    goal_selection_strategy: future
    n_sampled_goal: 4
  tau: 0.02
