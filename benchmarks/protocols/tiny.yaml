# A smoke test of the sweep machinery, not a measurement: 2 algorithms x 2 seeds, 2 robots,
# 256 frames each (a few seconds per run). The tests run the same sweep.
name: tiny
description: >-
  Smoke sweep: GDQ and QMIX, N = 2, seeds 0 and 1, 256 frames per run; checks that runs,
  resume, evaluation and the report work end to end. Its numbers mean nothing.
cost: "4 runs of ~5 s each plus ~10 s of start-up per worker; under a minute with --workers 2"
base:
  env.name: navigation
  env.num_envs: 2
  env.horizon: 200
  frames_per_batch: 32
  total_frames: 256
  replay.warmup_frames: 64
  replay.batch_size: 32
  replay.capacity: 4096
  logging.progress: false
  logging.interval_frames: 64
  eval.steps: 40
  eval.num_envs: 1
  eval.interval_frames: 0
  eval.gif: false
  model.num_cells: [32]
  checkpoint.interval_frames: 128
axes:
  algo: [gdq, qmix]
  n_robots: [2]
  seed: [0, 1]
evaluation:
  maps: [test]
  steps: 150
  num_envs: 2
  seed: 12345
keep_checkpoints: last
keep_final_buffer: false
