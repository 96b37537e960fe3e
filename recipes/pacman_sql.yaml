# SQLfD on Pacman: soft Q-learning with the DQfD margin loss (the paper's Sec. 4.2 and its hyperparameter table).
domain: pacman
agent: sql
train:
  episodes: 1000
  batch_size: 64
  updates_per_step: 1
  pretrain_steps: 1000
  initial_random_steps: 5000
replay:
  capacity: 50000
  alpha: 0.4
  beta: 0.6
  eps: 1.0e-6
  eps_demo: 1.0
  n_step: 3
  gamma: 0.99
sql:
  lr: 1.0e-4
  margin: 0.8
senet:
  lr: 1.0e-3
  updates_per_episode: 2
  success_capacity: 10000
  failure_capacity: 10000
shaping:
  scale: 0.05
  clip: 10.0
  nonpositive: true
profiles:
  smoke:
    tracking.rerun_every: 2
    tracking.checkpoint_every: 1
    train.episodes: 2
    train.batch_size: 8
    train.pretrain_steps: 4
    train.initial_random_steps: 20
    train.max_episode_steps: 15
    replay.capacity: 500
    senet.success_capacity: 500
    senet.failure_capacity: 500
    senet.batch_size: 8
  quick:
    train.episodes: 200
    train.initial_random_steps: 2000
    train.pretrain_steps: 200
  paper: {}
