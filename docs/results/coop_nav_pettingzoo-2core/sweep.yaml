name: coop_nav_pettingzoo
description: IQL, VDN, QMIX and GDQ on mpe2 simple_spread_v3 (3 agents, 3 landmarks,
  25-step episodes, local_ratio 0.5; 2x64 relu networks, gamma 0.95, L2 TD loss),
  5 seeds each, a budget of 40k env steps (1600 episodes) per run, then a greedy evaluation
  on 4 envs x 500 steps (80 episodes) with the same seed for every run.
cost: '20 runs x ~3.5-4 min (40k frames at ~290 frames/s, ~140 s, plus 5k updates
  at ~14 ms, ~70 s, at 1 torch thread under a load of 2-3 on 2 cores; ~15 s of evaluation)
  / 2 workers = ~35-40 min on 2 cores. The budget is past the point where the curve
  flattens: a GDQ run''s training reward, in 5k-step windows, was -27.8, -24.6, -21.7,
  then -20.6 to -21.5 in every window from 15k to 35k steps.'
base:
  env.name: coop_nav
  env.backend: pettingzoo
  env.max_steps: 25
  model.activation: relu
  env.num_envs: 8
  frames_per_batch: 64
  optim.updates_per_batch: 8
  total_frames: 40000
  exploration.anneal_frames: 16000
  replay.warmup_frames: 1000
  logging.interval_frames: 1024
  checkpoint.interval_frames: 10240
  eval.interval_frames: 0
  eval.steps: 25
  eval.num_envs: 2
  eval.gif: false
axes:
  algo:
  - gdq_paper
  - qmix
  - vdn
  - iql
  n_robots:
  - 3
  seed:
  - 0
  - 1
  - 2
  - 3
  - 4
  map:
  - train
per_value: {}
evaluation:
  maps:
  - train
  steps: 500
  num_envs: 4
  seed: 12345
keep_checkpoints: last
keep_final_buffer: false
machines: pooled
protocol_file: benchmarks/protocols/coop_nav_pettingzoo.yaml
protocol_sha256: 20585d05ad52ab6dd67e2e0aac2578c85f75f01d061b2b90a2de072c63fc0fd5
overrides:
- axes.algo=[gdq_paper,qmix,vdn,iql]
- axes.seed=[0,1,2,3,4]
