# Cooperative navigation (the paper's section III-C, Fig. 3) on mpe2's simple_spread_v3
# (PettingZoo), the particle envs of the paper.
#   python benchmarks/coop_nav.py --backend pettingzoo     (the report: benchmarks/coop_nav.py)
# mpe2 is not batched: its envs step one after the other in a SerialEnv, ~6 ms per env step
# (torchrl's PettingZooWrapper), ~250 frames/s at 1 thread, 15x slower than VMAS; so the budget
# here is 40k env steps with 4x more updates per frame. Same task defaults and the same relu
# networks as coop_nav_vmas.yaml otherwise (ENV_PRESETS["coop_nav"]).
name: coop_nav_pettingzoo
description: >-
  IQL, VDN, QMIX and GDQ on mpe2 simple_spread_v3 (3 agents, 3 landmarks, 25-step episodes,
  local_ratio 0.5; 2x64 relu networks, gamma 0.95, L2 TD loss), 5 seeds each, a budget of 40k
  env steps (1600 episodes) per run, then a greedy evaluation on 4 envs x 500 steps
  (80 episodes) with the same seed for every run.
cost: >-
  20 runs x ~3.5-4 min (40k frames at ~290 frames/s, ~140 s, plus 5k updates at ~14 ms, ~70 s,
  at 1 torch thread under a load of 2-3 on 2 cores; ~15 s of evaluation) / 2 workers =
  ~35-40 min on 2 cores. The budget is past the point where the curve flattens: a GDQ run's
  training reward, in 5k-step windows, was -27.8, -24.6, -21.7, then -20.6 to -21.5 in every
  window from 15k to 35k steps.
base:
  env.name: coop_nav
  env.backend: pettingzoo
  env.max_steps: 25
  model.activation: relu        # as coop_nav_vmas.yaml (why: there)
  env.num_envs: 8
  frames_per_batch: 64          # 8 steps of the 8 envs
  optim.updates_per_batch: 8    # 1 update per 8 env steps (VMAS: per 32): frames cost here
  total_frames: 40000
  exploration.anneal_frames: 16000    # the same 40 % of the budget as VMAS
  replay.warmup_frames: 1000
  logging.interval_frames: 1024
  checkpoint.interval_frames: 10240   # a killed run loses at most ~1 min
  eval.interval_frames: 0
  eval.steps: 25
  eval.num_envs: 2
  eval.gif: false
axes:
  algo: [gdq_paper, qmix, vdn, iql]  # GDQ with the paper's estimator: the reward is shared
  n_robots: [3]
  seed: [0, 1, 2, 3, 4]
evaluation:
  maps: [train]                 # coop_nav has no maps: the same task as in training
  steps: 500                    # 20 episodes per env
  num_envs: 4
  seed: 12345
machines: pooled                # a frame budget: runs of any machine are comparable
keep_checkpoints: last
keep_final_buffer: false
