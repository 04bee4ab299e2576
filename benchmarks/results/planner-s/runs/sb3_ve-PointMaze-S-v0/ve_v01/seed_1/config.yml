sb3_ve/PointMaze-S-v0:
  batch_size: 128
  buffer_size: 1000000
  gamma: 0.99
  imitation_coef: 0.1
  learning_rate: 0.001
  learning_starts: 2000
  monitor_kwargs: dict(info_keywords=('is_success',))
  n_subgoal_candidates: 4
  n_subgoal_samples: 10
  n_timesteps: 60000
  policy: MultiInputPolicy
  policy_kwargs:
    net_arch:
    - 128
    - 128
  replay_buffer_class: VirtualExperienceReplayBuffer
  replay_buffer_kwargs:
    density_scored_fraction: 1.0
    density_train_freq: 8
    n_candidates: 64
    virtual_fraction: 0.4
  subgoal_baseline: mean
  subgoal_batch_size: null
  subgoal_candidates: random
  subgoal_learning_rate: 0.0001
  subgoal_net_arch:
  - 128
  - 128
  subgoal_train_freq: 1
  subgoal_weighting: softmax
  tau: 0.005
