# SACfD on robot-push: the paper's hyperparameter table (its appendix) and the authors' SAC settings.
domain: robot-push
agent: sac
train:
  episodes: 3000
  batch_size: 64
  updates_per_step: 2
  pretrain_steps: 100
  initial_random_steps: 5000
replay:
  capacity: 200000
  alpha: 0.6
  beta: 0.4
  beta_final: 1.0
  beta_anneal_steps: 150000
  eps: 1.0e-6
  eps_demo: 1.0
  n_step: 5
  gamma: 0.99
sac:
  hidden: [256, 256]
senet:
  hidden: [400, 300]
  lr: 1.0e-3
  updates_per_episode: 2
shaping:
  scale: 0.05
  clip: 10.0
  nonpositive: true
profiles:
  smoke:
    tracking.rerun_every: 2
    tracking.checkpoint_every: 1
    train.episodes: 2
    train.batch_size: 16
    train.updates_per_step: 1
    train.pretrain_steps: 4
    train.initial_random_steps: 20
    train.max_episode_steps: 10
    replay.capacity: 1000
    senet.success_capacity: 1000
    senet.failure_capacity: 1000
    senet.batch_size: 16
  quick:
    # Claims 1 and 3 on a 2-core CPU: 1,000 episodes at the paper's settings, as for TD3.
    train.episodes: 1000
    tracking.rerun_every: 100
    tracking.checkpoint_every: 50
  paper: {}
