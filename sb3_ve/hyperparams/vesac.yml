# RL Zoo hyperparameters of VESAC (python -m sb3_ve.train --algo vesac --env <id>).
#
# Values are the paper's (Table 1, App. H) where they fit: learning rate 1e-3 (actor and critic),
# subgoal learning rate 1e-4, buffer 1e6, gamma 0.99, tau 5e-3 (0.02 on the point mazes), [256, 256] networks,
# actual:virtual goals 0.5:0.5 (virtual_fraction 0.4 of HER's 0.8 relabeled share), alpha
# (imitation_coef) 0.1, flow batch 1024 and learning rate 1e-3 (the buffer's defaults).
#
# Scaled down for CPU (marked "CPU" below): the batch size (paper: 2048 AntMaze, 1024 Reacher) and
# the budgets. On a 2-core CPU, SB3 SAC+HER runs PointMaze at ~80 env steps/s with batch 256 and
# ~10 with batch 2048; with sb3-ve 0.1's defaults VESAC was ~2.5x slower per step than SAC+HER (~30 env
# steps/s at batch 256); benchmarks/results/update_speed.json has today's defaults against 0.1's.
# learning_starts exceeds two episodes, so that virtual goals (from another finished episode) exist.
# Full-state goals: the task density uses the goal's xy only (task_feature_indices [0, 1]), as the
# authors' code does.

# ---------------------------------------------------------------- PointMaze (point mass, xy goals)
sb3_ve/PointMaze-U-v0: &point-xy
  n_timesteps: !!float 1e5            # CPU budget (~1 h of VESAC at batch 256 with sb3-ve 0.1's defaults)
  policy: MultiInputPolicy
  learning_rate: !!float 1e-3
  buffer_size: 1000000
  batch_size: 256                     # CPU: paper 2048 (AntMaze)
  learning_starts: 1000               # authors' code 10k; CPU budget (U episodes: 300 steps)
  gamma: 0.99
  tau: 0.02                           # point mass: 4x the paper's 5e-3, measured (docs' Method page)
  imitation_coef: 0.1
  replay_buffer_class: VirtualExperienceReplayBuffer
  replay_buffer_kwargs:
    virtual_fraction: 0.4             # actual:virtual = 0.5:0.5
  policy_kwargs:
    net_arch: [256, 256]
    subgoal_learning_rate: !!float 1e-4
  monitor_kwargs: "dict(info_keywords=('is_success',))"   # success column in RL Zoo's monitor.csv (a tuple: a string)

sb3_ve/PointMaze-S-v0: &point-xy-large
  <<: *point-xy
  n_timesteps: !!float 2e5            # CPU budget
  learning_starts: 2000               # authors' code 10k; CPU budget (S/W/Pi episodes: 700-800 steps)
sb3_ve/PointMaze-W-v0: *point-xy-large
sb3_ve/PointMaze-Pi-v0: *point-xy-large
sb3_ve/PointMaze-U-Constrained-v0: *point-xy

# ---------------------------------------------------------------- PointMaze, full-state goals
sb3_ve/PointMaze-U-FullState-v0: &point-full
  <<: *point-xy
  replay_buffer_kwargs:
    virtual_fraction: 0.4             # actual:virtual = 0.5:0.5
    task_feature_indices: [0, 1]      # density over the goals' xy
sb3_ve/PointMaze-S-FullState-v0: &point-full-large
  <<: *point-full
  n_timesteps: !!float 2e5            # CPU budget
  learning_starts: 2000               # authors' code 10k; CPU budget
sb3_ve/PointMaze-W-FullState-v0: *point-full-large
sb3_ve/PointMaze-Pi-FullState-v0: *point-full-large
sb3_ve/PointMaze-U-FullState-Constrained-v0: *point-full

# ---------------------------------------------------------------- AntMaze (600-step episodes, App. F.3)
sb3_ve/AntMaze-U-v0: &ant-xy
  <<: *point-xy
  tau: 0.005                          # the paper's: the point mazes' 0.02 is not measured here
  n_timesteps: !!float 1.5e5          # paper: AntMaze-U checkpoint of Fig. 12 (150k); ~1.5 h or more of VESAC on a CPU
  batch_size: 256                     # CPU: paper 2048
  learning_starts: 10000              # authors' code
sb3_ve/AntMaze-S-v0:
  <<: *ant-xy
  n_timesteps: !!float 2e5            # paper: AntMaze-S checkpoint of Fig. 12
sb3_ve/AntMaze-W-v0:
  <<: *ant-xy
  n_timesteps: !!float 5e5            # paper: AntMaze-W checkpoint of Fig. 12
sb3_ve/AntMaze-Pi-v0:
  <<: *ant-xy
  n_timesteps: !!float 3e5            # paper: AntMaze-Pi checkpoint of Fig. 12
sb3_ve/AntMaze-U-Constrained-v0: *ant-xy

# ---------------------------------------------------------------- AntMaze, full-state goals (paper §5.1)
sb3_ve/AntMaze-U-FullState-v0: &ant-full
  <<: *ant-xy
  replay_buffer_kwargs:
    virtual_fraction: 0.4             # actual:virtual = 0.5:0.5
    task_feature_indices: [0, 1]      # density over the goals' xy (authors' code)
sb3_ve/AntMaze-S-FullState-v0:
  <<: *ant-full
  n_timesteps: !!float 2e5            # paper: AntMaze-S checkpoint of Fig. 12
sb3_ve/AntMaze-W-FullState-v0:
  <<: *ant-full
  n_timesteps: !!float 5e5            # paper: AntMaze-W checkpoint of Fig. 12
sb3_ve/AntMaze-Pi-FullState-v0:
  <<: *ant-full
  n_timesteps: !!float 3e5            # paper: AntMaze-Pi checkpoint of Fig. 12
sb3_ve/AntMaze-U-FullState-Constrained-v0: *ant-full

# ---------------------------------------------------------------- arms (100-step episodes)
sb3_ve/Reacher7DoF-v0: &arm
  <<: *point-xy
  tau: 0.005                          # the paper's: the point mazes' 0.02 is not measured here
  n_timesteps: !!float 1e5            # CPU budget
  batch_size: 256                     # CPU: paper 1024 (Reacher)
  learning_starts: 1000               # authors' code 10k; CPU budget
FetchReach-v4:
  <<: *arm
  n_timesteps: !!float 2e4            # not in the paper; FetchReach is solved within ~10k steps by SAC+HER

# ---------------------------------------------------------------- pixels (paper §5.1, App. G: Sawyer push)
sb3_ve/PixelPush-v0:
  n_timesteps: !!float 2e4            # CPU budget (paper: GPU, ~1e6 steps)
  policy: MultiInputPolicy            # ImageGoalExtractor (32-d latent, critic-trained) is chosen for image goals
  env_kwargs:
    image_size: 32                    # CPU: paper 84 (the env's default)
  learning_rate: !!float 1e-3
  buffer_size: 20000                  # every image of every transition is stored: ~6 * 3 * 32^2 bytes each
  batch_size: 64                      # CPU
  learning_starts: 500                # 10 episodes of 50 steps
  gamma: 0.99
  tau: 0.005
  imitation_coef: 0.1
  n_subgoal_samples: 4                # kept for PixelPush (VESAC's default: 2); App. G: 10
  replay_buffer_class: VirtualExperienceReplayBuffer
  replay_buffer_kwargs:
    virtual_fraction: 0.4             # relabels goal images and paired goal states together
  policy_kwargs:
    net_arch: [128, 128]              # CPU: paper [256, 256]
    subgoal_net_arch: [128, 128]      # CPU: paper [256, 256]
    subgoal_learning_rate: !!float 1e-4
  monitor_kwargs: "dict(info_keywords=('is_success',))"

# ---------------------------------------------------------------- PointMaze -v1 (5 simulation steps per env step)
# The -v0 entries' values, so that gamma, tau, networks and batch stay identical across methods: U and the
# constrained U take U's, the other mazes (Large and Giant and their stitching split too) those of S, W and Pi.
sb3_ve/PointMaze-U-v1: *point-xy
sb3_ve/PointMaze-S-v1: *point-xy-large
sb3_ve/PointMaze-W-v1: *point-xy-large
sb3_ve/PointMaze-Pi-v1: *point-xy-large
sb3_ve/PointMaze-Large-v1: *point-xy-large
sb3_ve/PointMaze-Giant-v1: *point-xy-large
sb3_ve/PointMaze-U-Constrained-v1: *point-xy
sb3_ve/PointMaze-Large-Stitch-v1: *point-xy-large
sb3_ve/PointMaze-Giant-Stitch-v1: *point-xy-large
sb3_ve/PointMaze-U-FullState-v1: *point-full
sb3_ve/PointMaze-S-FullState-v1: *point-full-large
sb3_ve/PointMaze-W-FullState-v1: *point-full-large
sb3_ve/PointMaze-Pi-FullState-v1: *point-full-large
sb3_ve/PointMaze-Large-FullState-v1: *point-full-large
sb3_ve/PointMaze-Giant-FullState-v1: *point-full-large
sb3_ve/PointMaze-U-FullState-Constrained-v1: *point-full
sb3_ve/PointMaze-Large-FullState-Stitch-v1: *point-full-large
sb3_ve/PointMaze-Giant-FullState-Stitch-v1: *point-full-large

# ---------------------------------------------------------------- the authors' Ant mazes (multiworld / LEAP, 600-step episodes)
# sb3_ve/AntULong (U), AntFbMed (S), AntMazeMed (Pi), AntFgMed (W): full-state goals (the authors', density over the
# goals' xy), -XY: xy goals. The settings of the AntMaze entries above; budgets at the paper's Fig. 12 checkpoints.
sb3_ve/AntULong-v0: &mw-ant-full
  <<: *ant-full
  n_timesteps: !!float 1.5e5          # paper: U checkpoint of Fig. 12
sb3_ve/AntFbMed-v0:
  <<: *mw-ant-full
  n_timesteps: !!float 2e5            # paper: S checkpoint of Fig. 12
sb3_ve/AntMazeMed-v0:
  <<: *mw-ant-full
  n_timesteps: !!float 3e5            # paper: Pi checkpoint of Fig. 12
sb3_ve/AntFgMed-v0:
  <<: *mw-ant-full
  n_timesteps: !!float 5e5            # paper: W checkpoint of Fig. 12
sb3_ve/AntULong-XY-v0: &mw-ant-xy
  <<: *ant-xy
  n_timesteps: !!float 1.5e5          # paper: U checkpoint of Fig. 12
sb3_ve/AntFbMed-XY-v0:
  <<: *mw-ant-xy
  n_timesteps: !!float 2e5            # paper: S checkpoint of Fig. 12
sb3_ve/AntMazeMed-XY-v0:
  <<: *mw-ant-xy
  n_timesteps: !!float 3e5            # paper: Pi checkpoint of Fig. 12
sb3_ve/AntFgMed-XY-v0:
  <<: *mw-ant-xy
  n_timesteps: !!float 5e5            # paper: W checkpoint of Fig. 12
