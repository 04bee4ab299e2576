sb3_ve/PointMaze-Pi-v0:
  batch_size: 128
  buffer_size: 1000000
  gamma: 0.99
  imitation_coef: 0.1
  learning_rate: 0.001
  learning_starts: 2000
  monitor_kwargs: dict(info_keywords=('is_success',))
  n_timesteps: 150000
  policy: MultiInputPolicy
  policy_kwargs:
    net_arch:
    - 128
    - 128
  replay_buffer_class: VirtualExperienceReplayBuffer
  replay_buffer_kwargs:
    virtual_fraction: 0.4
  subgoal_learning_rate: 0.0001
  subgoal_net_arch:
  - 128
  - 128
  tau: 0.02
