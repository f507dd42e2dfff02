name: tiny
description: 'Smoke protocol (not a result): GDQ and QMIX, N = 2, seeds 0 and 1, 256
  frames per run; checks that runs, resume, evaluation and the report work end to
  end. Its numbers mean nothing.'
cost: 'Measured: 45 s of CPU (user + system) for the 4 runs, the sweep and its start-up,
  2 min 14 s of wall time with --workers 2 on a 2-core AMD EPYC under a load of ~7
  (6-8 s of training and 16-37 s of wall time per run, with the greedy evaluation).'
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
  model.num_cells:
  - 32
  checkpoint.interval_frames: 128
axes:
  algo:
  - gdq
  - qmix
  n_robots:
  - 2
  seed:
  - 0
  - 1
  map:
  - train
per_value: {}
evaluation:
  maps:
  - test
  steps: 150
  num_envs: 2
  seed: 12345
keep_checkpoints: last
keep_final_buffer: false
machines: pooled
protocol_file: benchmarks/protocols/tiny.yaml
protocol_sha256: b0ce64422fe216a47732a2d15384357dbb31e28fed6759f15277cea0edcd3def
overrides: []
