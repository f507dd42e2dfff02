# Cooperative navigation (the paper's section III-C, Fig. 3) on VMAS's batched simple_spread.
#   python benchmarks/coop_nav.py --backend vmas           (the report: benchmarks/coop_nav.py)
# Safe to interrupt: rerun the same command; finished runs are skipped, killed ones continue
# from their last checkpoint. The task's own defaults (3 agents, 2x64 tanh networks with linear
# V/A heads, lr 1e-3, 32 envs, 256 frames and 8 updates per batch, replay 100k, epsilon 1 ->
# 0.05 over 60k frames) come from ENV_PRESETS["coop_nav"]; every run's result.json holds its
# resolved config. One change from the paper's networks: relu instead of tanh (see base).
name: coop_nav_vmas
description: >-
  IQL, VDN, QMIX and GDQ on VMAS simple_spread (3 agents, 3 landmarks, 25-step episodes,
  5 discrete moves; 2x64 relu networks, gamma 0.95, L2 TD loss), 5 seeds each, a budget of
  300k env steps (12000 episodes) per run, then a greedy evaluation on 16 envs x 500 steps
  (320 episodes) with the same seed for every run. The paper trains ~100 min per method; here
  the budget is where the learning curve has flattened: a 360k-step GDQ run's training reward,
  in 40k-step windows, was -139.8, -128.9, -124.6, then between -123.3 and -131.2 in every
  window from 80k to 360k, so the last ~200k steps of a run are on the plateau.
cost: >-
  Measured for GDQ: 1.35k env steps/s at 1 torch thread with another run on the second core
  (2-core AMD EPYC), so ~225 s of training per run, plus ~15 s of start-up and evaluation;
  20 runs / 2 workers: ~40 min on 2 cores, plus ~1 min for the report. Disk: ~0.1 GB per run
  while running, ~1 MB per finished run. The report states the measured wall time per run.
base:
  env.name: coop_nav
  env.backend: vmas
  env.max_steps: 25
  # the paper's tanh did not learn here in 4 trials (130-150k frames; GDQ and IQL, smooth L1 or
  # L2, gamma 0.99 or 0.95): the hidden units saturate to carry the values' -100 offset and V's
  # spread over states stayed below 1; with relu GDQ's greedy reward was -126.7 after 94k
  # frames (random: -142.8). Trials: n_step 3, global_value_weight 1 (as the preset)
  model.activation: relu
  total_frames: 300000          # epsilon 1 -> 0.05 over the first 60k (the preset)
  replay.warmup_frames: 2000
  checkpoint.interval_frames: 100000  # a killed run loses at most ~75 s
  eval.interval_frames: 0       # the trainer's own greedy check only at the end, short:
  eval.steps: 25                # the protocol's evaluation is the `evaluation` section
  eval.num_envs: 2
  eval.gif: false
axes:
  algo: [gdq_paper, qmix, vdn, iql]  # GDQ with the paper's estimator: the reward is shared
  n_robots: [3]
  seed: [0, 1, 2, 3, 4]
evaluation:
  maps: [train]                 # coop_nav has no maps: the same task as in training
  steps: 500                    # 20 episodes per env
  num_envs: 16
  seed: 12345                   # the same episodes for every algorithm and seed
machines: pooled                # a frame budget: runs of any machine are comparable
keep_checkpoints: last
keep_final_buffer: false
