name: coop_nav_vmas
description: 'IQL, VDN, QMIX and GDQ on VMAS simple_spread (3 agents, 3 landmarks,
  25-step episodes, 5 discrete moves; 2x64 relu networks, gamma 0.95, L2 TD loss),
  5 seeds each, a budget of 300k env steps (12000 episodes) per run, then a greedy
  evaluation on 16 envs x 500 steps (320 episodes) with the same seed for every run.
  The paper trains ~100 min per method; here the budget is where the learning curve
  has flattened: a 360k-step GDQ run''s training reward, in 40k-step windows, was
  -139.8, -128.9, -124.6, then between -123.3 and -131.2 in every window from 80k
  to 360k, so the last ~200k steps of a run are on the plateau.'
cost: 'Measured for GDQ: 1.35k env steps/s at 1 torch thread with another run on the
  second core (2-core AMD EPYC), so ~225 s of training per run, plus ~15 s of start-up
  and evaluation; 20 runs / 2 workers: ~40 min on 2 cores, plus ~1 min for the report.
  Disk: ~0.1 GB per run while running, ~1 MB per finished run. The report states the
  measured wall time per run.'
base:
  env.name: coop_nav
  env.backend: vmas
  env.max_steps: 25
  model.activation: relu
  total_frames: 300000
  replay.warmup_frames: 2000
  checkpoint.interval_frames: 100000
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
  num_envs: 16
  seed: 12345
keep_checkpoints: last
keep_final_buffer: false
machines: pooled
protocol_file: benchmarks/protocols/coop_nav_vmas.yaml
protocol_sha256: 18d7e2940bafcf22d4d9572c0e7cf9503175e456c0544cf7679e0f07f96490b6
overrides:
- axes.algo=[gdq_paper,qmix,vdn,iql]
- axes.seed=[0,1,2,3,4]
