# The paper's navigation protocol in full (section IV-B and Table I):
#   torchrl-gdq bench benchmarks/protocols/paper_full.yaml --workers 2 --report
#   torchrl-gdq bench benchmarks/protocols/paper_full.yaml --ray-address auto --workers 64 --report
# Resumable: rerun the same command after an interruption.
name: paper_full
description: >-
  The paper's multi-robot navigation protocol: GDQ vs QMIX, with VDN and IQL, N = 2, 4 and 8
  robots, 10 seeds each, the paper's network (FC128 ReLU, LSTM 64 over the last 4
  observations, FC64 per V/A stream), 500k frames per run (16 envs: ~2000 epochs per robot,
  past the ~1700 at which the paper's GDQ reaches ~90 % with N = 4), training curves of success
  over each robot's last 100 epochs, then a greedy evaluation on the unseen `test` map with the
  same goal sequence for every run: reward, steps, collision % (Table I).
cost: >-
  Computed from the budget, not measured: 120 runs x 500k frames = 60M frames. At this
  network's rates at one torch thread on a shared 2-core AMD EPYC (124 frames/s with N = 4, 85
  with N = 8; N = 2 taken as N = 4) that is about 145 run-hours: ~3 days with --workers 2 on
  2 cores, ~2.5 h on a 64-core Ray cluster (--workers 64; the N = 8 runs, ~1.6 h each, set the
  floor). Disk: up to ~2.5 GB per running N = 8 run (the replay buffer in its checkpoint),
  ~10 MB per finished run.
base:
  env.name: navigation
  total_frames: 500000
  model.core: lstm
  model.num_cells: [128]
  model.stream_cells: 64
  env.history: 4
  logging.interval_frames: 5000
  checkpoint.interval_frames: 50000
  eval.interval_frames: 50000   # the trainer's greedy check during training (eval.csv)
  eval.steps: 300
  eval.num_envs: 4
  eval.gif: false
axes:
  algo: [gdq, qmix, vdn, iql]
  n_robots: [2, 4, 8]
  seed: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
  map: [train]
evaluation:
  maps: [test]
  steps: 1000
  num_envs: 8
  seed: 12345
machines: pooled                # a frame budget: runs of any machine are comparable
keep_checkpoints: last
keep_final_buffer: false
