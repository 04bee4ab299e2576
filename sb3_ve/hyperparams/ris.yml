# RL Zoo hyperparameters of the RIS baseline (Chane-Sane et al., 2021): python -m sb3_ve.train --algo ris --env <id>.
#
# RIS is VESAC with RIS's estimator and RIS's settings, not a copy of the algorithm (`ris` runs the VESAC class):
# * relabeling: 20 % of the rows keep their goal, 40 % take a future goal of their own episode (HER) and 40 % the
#   achieved goal of a uniformly random buffer state: virtual_goal_selection uniform, virtual_fraction 0.4 with the
#   default actual_fraction (0.8 - 0.4), i.e. no curriculum. sb3-ve's random goals come from *other* episodes (RIS's
#   may come from the row's own), see the docs' Method page;
# * subgoal candidates: one uniformly random buffer state per row (planner_kwargs subgoal_candidates random,
#   n_subgoal_candidates 1);
#   cost max(|V(s, sg)|, |V(sg, g)|) with V clamped to [-100, 0] (the defaults); softmax(adv / 0.1) weights over the
#   whole batch; a Laplace pi^h with learning rate 1e-4;
# * imitation: the reverse KL to the mixture of the 10 priors at the actor's reparameterised sample
#   (imitation_kwargs kl_estimator reverse_mixture), alpha 0.1; no entropy term and no temperature (ent_coef 0.0).
# * target networks: RIS's tau 5e-3 on the ant; 0.02 on the point mazes, as vesac.yml and sac.yml have there (measured
#   for VE and SAC + HER, docs' Method page), so that every critic of a point-maze suite updates at one rate.
# RIS's actor learning rate is 1e-4 and its critic's 1e-3; SB3's SAC (and so VESAC) has one learning rate, 1e-3 here.
#
# Sizes and budgets are those of vesac.yml and sac.yml (batch 256 instead of the paper's 2048, marked CPU there).

# ---------------------------------------------------------------- PointMaze (point mass, xy goals)
sb3_ve/PointMaze-U-v0: &point-xy
  n_timesteps: !!float 1e5            # CPU budget
  policy: MultiInputPolicy
  learning_rate: !!float 1e-3         # RIS: critic 1e-3, actor 1e-4 (one rate in SB3)
  buffer_size: 1000000
  batch_size: 256                     # CPU: RIS 2048 (AntMaze)
  learning_starts: 1000               # CPU budget (U episodes: 300 steps)
  gamma: 0.99
  tau: 0.02                           # point mass: 4x the paper's 5e-3, measured (docs' Method page)
  ent_coef: 0.0                       # RIS: no entropy term, no temperature
  imitation_coef: 0.1                 # RIS's alpha
  n_subgoal_samples: 10
  subgoal_temperature: 0.1
  imitation_kwargs:
    kl_estimator: reverse_mixture
  planner_kwargs:
    subgoal_candidates: random
    n_subgoal_candidates: 1
    subgoal_weighting: softmax
    subgoal_baseline: mean            # RIS: advantage = cost of pi^h's mean - cost of the candidate
    subgoal_batch_size: null          # RIS: pi^h on the whole batch
    subgoal_train_freq: 1             # RIS: pi^h on every gradient step
  replay_buffer_class: VirtualExperienceReplayBuffer
  replay_buffer_kwargs:
    virtual_fraction: 0.4             # 40 % random buffer goals, 40 % future goals, 20 % original goals
    virtual_goal_selection: uniform   # no curriculum
  policy_kwargs:
    net_arch: [256, 256]
    subgoal_distribution: laplace
    subgoal_learning_rate: !!float 1e-4
  monitor_kwargs: "dict(info_keywords=('is_success',))"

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
  learning_starts: 2000
sb3_ve/PointMaze-W-FullState-v0: *point-full-large
sb3_ve/PointMaze-Pi-FullState-v0: *point-full-large
sb3_ve/PointMaze-U-FullState-Constrained-v0: *point-full

# ---------------------------------------------------------------- AntMaze (600-step episodes)
sb3_ve/AntMaze-U-v0: &ant-xy
  <<: *point-xy
  tau: 0.005                          # the paper's: the point mazes' 0.02 is not measured here
  n_timesteps: !!float 1.5e5
  learning_starts: 10000              # RIS's code
sb3_ve/AntMaze-U-FullState-v0: *ant-xy
sb3_ve/AntMaze-U-Constrained-v0: *ant-xy
sb3_ve/AntMaze-U-FullState-Constrained-v0: *ant-xy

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
# RIS's own ant mazes: sb3_ve/AntULong (U), AntFbMed (S), AntMazeMed (Pi), AntFgMed (W), full-state goals; -XY: xy goals.
# The settings of the AntMaze entries above; budgets at the VE paper's Fig. 12 checkpoints.
sb3_ve/AntULong-v0: &mw-ant
  <<: *ant-xy
  n_timesteps: !!float 1.5e5          # VE paper: U checkpoint of Fig. 12
sb3_ve/AntFbMed-v0: &mw-ant-s
  <<: *mw-ant
  n_timesteps: !!float 2e5            # VE paper: S checkpoint of Fig. 12
sb3_ve/AntMazeMed-v0: &mw-ant-pi
  <<: *mw-ant
  n_timesteps: !!float 3e5            # VE paper: Pi checkpoint of Fig. 12
sb3_ve/AntFgMed-v0: &mw-ant-w
  <<: *mw-ant
  n_timesteps: !!float 5e5            # VE paper: W checkpoint of Fig. 12
sb3_ve/AntULong-XY-v0: *mw-ant
sb3_ve/AntFbMed-XY-v0: *mw-ant-s
sb3_ve/AntMazeMed-XY-v0: *mw-ant-pi
sb3_ve/AntFgMed-XY-v0: *mw-ant-w
