# The paper's navigation comparison (section IV-B, Table I) with the package's training defaults.
#   python benchmarks/reproduce.py defaults --workers 2 --publish docs/results
#   (or: torchrl-gdq bench benchmarks/protocols/paper_defaults.yaml --workers 2 --report)
# Safe to interrupt at any time: rerun the same command; finished runs are skipped and killed
# ones continue from their last checkpoint (every 100k env steps), so the sweep can be spread
# over several sittings or machines (a frame budget: every machine's runs are comparable).
name: paper_defaults
description: >-
  GDQ with the paper's estimator (gdq_paper: an MLP over all V_j, V_G fitted to
  R + gamma^n V_G') and with the navigation default (gdq: V_G,i = V_i + w mean_j!=i V_j + b,
  fitted with the robots' advantages), QMIX, VDN and IQL; N = 2, 4 and 8 robots, 5 seeds each (the paper: 10), the
  navigation training defaults (MLP 128-128 relu, 64-wide V/A streams, 10-step returns,
  prioritized replay, each robot paid for its own progress), trained on the `train` map for a
  frame budget per robot count at which the learning-speed tables show GDQ's training success
  levelling off (N = 2: 300k env steps, N = 4: 400k, N = 8: 600k), then evaluated greedily on
  the unseen `test` map with the same goal sequence for every run (1000 steps x 8 envs).
cost: >-
  Measured over the 75 runs on a 2-core AMD EPYC (Zen 3), two runs at a time, 1 torch thread
  each: training 220-383 s per run at N = 2 (300k env steps, 0.78-1.37k/s), 398-732 s at
  N = 4 (400k, 0.55-1.0k/s) and 784-1972 s at N = 8 (600k, 0.30-0.77k/s; QMIX the slowest),
  ~10 s more each for start-up, checkpoints and the evaluation: 13.9 h of training and 14.1 h
  of wall time in all (~2.8 run-hours per seed), ~7 h with --workers 2 on 2 cores. Disk:
  ~0.5 GB per running N = 8 run (the replay buffer in its checkpoint), a few MB per finished
  run.
base:
  env.name: navigation
  logging.interval_frames: 5000
  eval.interval_frames: 0       # the trainer's own greedy check only at the end, short:
  eval.steps: 100               # the protocol's evaluation is the `evaluation` section
  eval.num_envs: 2
  eval.gif: false
per_value:
  n_robots:
    2: {total_frames: 300000}
    4: {total_frames: 400000}
    8: {total_frames: 600000}
axes:
  algo: [gdq, gdq_paper, qmix, vdn, iql]
  n_robots: [2, 4, 8]
  seed: [0, 1, 2, 3, 4]
  map: [train]
evaluation:
  maps: [test]                  # the unseen map of the paper's Table I
  steps: 1000
  num_envs: 8
  seed: 12345                   # the same goals for every algorithm and seed
machines: pooled                # a frame budget: runs of any machine are comparable
keep_checkpoints: last
keep_final_buffer: false
