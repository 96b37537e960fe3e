# TD3fD on robot-remove-and-push: the paper's hyperparameter table (its appendix) and, where it is silent, the authors' code.
domain: robot-remove-and-push
agent: td3
train:
  episodes: 6000            # the paper's figure budget
  batch_size: 64
  updates_per_step: 2
  pretrain_steps: 200
  initial_random_steps: 5000
replay:
  capacity: 200000
  alpha: 0.3
  beta: 1.0
  eps: 1.0e-6
  eps_demo: 1.0
  n_step: 5
  gamma: 0.99
td3:
  hidden: [400, 300]
  lr_actor: 3.0e-4
  lr_critic: 3.0e-4
  tau: 1.0e-3
  policy_delay: 2
  target_noise_clip: 0.5
  expl_noise: 0.1
  expl_noise_final: 0.005
  expl_noise_decay_steps: 5000
  weight_decay: 1.0e-5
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
    train.episodes: 300
    train.initial_random_steps: 2000
  paper: {}
