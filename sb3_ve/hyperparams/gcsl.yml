# RL Zoo hyperparameters of the GCSL baseline (python -m sb3_ve.train --algo gcsl --env <id>).
#
# GCSL (Ghosh et al., 2021): iterated hindsight behaviour cloning, no critic (sb3_ve.gcsl.GCSL).
# The same batch sizes, networks, buffers and budgets as sac.yml, so that GCSL and SAC + HER are
# compared at equal scale; learning rate 5e-4, one gradient step per env step, and future-goal
# relabeling of every row are the authors' code (gcsl/algo/variants.py).
# The VE paper tunes GCSL like VE (App. H) but reports no values.
#
# Every row is relabeled with a future achieved goal of its own episode: the VE buffer with
# virtual_fraction 0 and actual_fraction 1 (GCSL's default buffer, written out here).
# Scaled down for CPU (marked "CPU" below) like sac.yml: the batch sizes and the budgets.
# PixelPush is left out: the VE paper runs GCSL on state-based tasks only (Fig. 4).

# ---------------------------------------------------------------- PointMaze (point mass, xy goals)
sb3_ve/PointMaze-U-v0: &point-xy
  n_timesteps: !!float 1e5            # CPU budget (sac.yml's)
  policy: MultiInputPolicy
  learning_rate: !!float 5e-4         # authors' code
  buffer_size: 1000000
  batch_size: 256                     # CPU: sac.yml's (paper 2048 for AntMaze; authors' GCSL code 256)
  learning_starts: 1000               # random-action steps; authors' code 10k; CPU budget (U episodes: 300 steps)
  train_freq: 1                       # one gradient step per env step: the authors' ratio (they update after
  gradient_steps: 1                   # each episode: train_freq [1, episode], gradient_steps -1, one env only)
  exploration: sample                 # act with samples of the stochastic policy (the paper)
  replay_buffer_class: VirtualExperienceReplayBuffer
  replay_buffer_kwargs:
    virtual_fraction: 0.0
    actual_fraction: 1.0              # every row relabeled (no real, original-goal rows)
    goal_selection_strategy: future
  policy_kwargs:
    net_arch: [256, 256]              # sac.yml's (authors' code [400, 300])
  monitor_kwargs: "dict(info_keywords=('is_success',))"   # success column in RL Zoo's monitor.csv

sb3_ve/PointMaze-S-v0: &point-xy-large
  <<: *point-xy
  n_timesteps: !!float 2e5            # CPU budget
  learning_starts: 2000               # CPU budget (S/W/Pi episodes: 700-800 steps)
sb3_ve/PointMaze-W-v0: *point-xy-large
sb3_ve/PointMaze-Pi-v0: *point-xy-large
sb3_ve/PointMaze-U-Constrained-v0: *point-xy

# ---------------------------------------------------------------- PointMaze, full-state goals
sb3_ve/PointMaze-U-FullState-v0: &point-full
  <<: *point-xy
sb3_ve/PointMaze-S-FullState-v0: &point-full-large
  <<: *point-full
  n_timesteps: !!float 2e5            # CPU budget
  learning_starts: 2000               # CPU budget
sb3_ve/PointMaze-W-FullState-v0: *point-full-large
sb3_ve/PointMaze-Pi-FullState-v0: *point-full-large
sb3_ve/PointMaze-U-FullState-Constrained-v0: *point-full

# ---------------------------------------------------------------- AntMaze (600-step episodes, App. F.3)
sb3_ve/AntMaze-U-v0: &ant-xy
  <<: *point-xy
  n_timesteps: !!float 1.5e5          # paper: AntMaze-U checkpoint of Fig. 12 (150k)
  batch_size: 256                     # CPU: paper 2048
  learning_starts: 10000              # authors' code (random-action steps)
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
# GCSL needs no reward, only achieved goals: the reacher's and Fetch's goals are relabeled as the mazes'.
sb3_ve/Reacher7DoF-v0: &arm
  <<: *point-xy
  n_timesteps: !!float 1e5            # CPU budget
  batch_size: 256                     # CPU: paper 1024 (Reacher)
  learning_starts: 1000               # CPU budget
FetchReach-v4:
  <<: *arm
  n_timesteps: !!float 2e4            # sac.yml's (not in the paper)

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
# sb3_ve/AntULong (U), AntFbMed (S), AntMazeMed (Pi), AntFgMed (W): full-state goals; -XY: xy goals. sac.yml's sizes.
sb3_ve/AntULong-v0: &mw-ant
  <<: *ant-full
  n_timesteps: !!float 1.5e5          # paper: U checkpoint of Fig. 12
sb3_ve/AntFbMed-v0: &mw-ant-s
  <<: *mw-ant
  n_timesteps: !!float 2e5            # paper: S checkpoint of Fig. 12
sb3_ve/AntMazeMed-v0: &mw-ant-pi
  <<: *mw-ant
  n_timesteps: !!float 3e5            # paper: Pi checkpoint of Fig. 12
sb3_ve/AntFgMed-v0: &mw-ant-w
  <<: *mw-ant
  n_timesteps: !!float 5e5            # paper: W checkpoint of Fig. 12
sb3_ve/AntULong-XY-v0: *mw-ant
sb3_ve/AntFbMed-XY-v0: *mw-ant-s
sb3_ve/AntMazeMed-XY-v0: *mw-ant-pi
sb3_ve/AntFgMed-XY-v0: *mw-ant-w
