# The paper's navigation protocol, cut to fit in under an hour on a 2-core CPU.
#   torchrl-gdq bench benchmarks/protocols/paper_quick.yaml --workers 2 --report
# (or: python benchmarks/reproduce.py quick). Safe to interrupt: rerun the same command and
# finished runs are skipped, killed ones continue from their last checkpoint.
name: paper_quick
description: >-
  Quick form of the paper's multi-robot navigation protocol: GDQ vs QMIX, N = 2, 4 and 8
  robots, 3 seeds (the paper: 10), each run trained for 270 s of wall-clock training time
  (the paper: ~150-190 min for N = 4), then evaluated greedily on the unseen `test` map with
  the same goal sequence for every run (1000 steps x 8 envs). It shows the protocol and the
  trends; it is far too short to reach the paper's success rates.
cost: >-
  Computed from the budget, not measured: 18 runs x 270 s of training = 81 min of training,
  ~41 min with --workers 2, plus each run's start-up, checkpoints and greedy evaluation. The
  frames a run reaches depend on the CPU (a time budget), so machines are reported apart.
base:
  env.name: navigation
  time_budget_s: 270            # the budget of each run (training time, wall clock)
  total_frames: 2000000         # a cap that the time budget reaches first
  replay.capacity: 100000       # a run collects at most ~130k transitions
  logging.interval_frames: 2000
  checkpoint.interval_frames: 20000   # a killed run loses at most ~2 min
  eval.interval_frames: 0       # the trainer's own greedy check only at the end, short:
  eval.steps: 100               # the protocol's evaluation is the `evaluation` section
  eval.num_envs: 2
  eval.gif: false
axes:
  algo: [gdq, qmix]
  n_robots: [2, 4, 8]
  seed: [0, 1, 2]
  map: [train]
evaluation:
  maps: [test]                  # the unseen map of the paper's Table I
  steps: 1000
  num_envs: 8
  seed: 12345                   # the same goals for every algorithm and seed
machines: separate              # a time budget: a faster machine trains further
keep_checkpoints: last
keep_final_buffer: false
