sb3_ve/PointMaze-U-Constrained-v0:
  batch_size: 128
  buffer_size: 1000000
  exploration: sample
  gradient_steps: 1
  learning_rate: 0.0005
  learning_starts: 1000
  monitor_kwargs: dict(info_keywords=('is_success',))
  n_timesteps: 40000
  policy: MultiInputPolicy
  policy_kwargs:
    net_arch:
    - 128
    - 128
  replay_buffer_class: VirtualExperienceReplayBuffer
  replay_buffer_kwargs:
    actual_fraction: 1.0
    goal_selection_strategy: future
    virtual_fraction: 0.0
  train_freq: 1
