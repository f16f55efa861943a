# The paper's learner: ACKTR with Table I's settings on Map 1, same env and network as stage 1 of
# the shipped PPO policy (configs/clover_ppo.yaml), so the two compare like for like.
# `ppmc-train --config configs/clover_acktr.yaml --out runs/clover_acktr`
algo: acktr
seed: 1
total_timesteps: 1500000
n_envs: 8                 # the paper used 32; 8 keeps 2 cores busy without thrashing
net_arch: [80, 80, 80, 80, 80]
activation: tanh
normalize_reward: true
checkpoint_every_steps: 50000
eval_every_steps: 100000
eval_cases: ["1", "2", "3", "4"]
eval_trials: 1
env:
  map: "1"
  layout: ego-20
  num_waypoints: 2
  perimeter_half_m: 5.0
  reach_box_m: [0.5, 0.5]
  time_limit_s: 100.0
  time_extension_s: 100.0
  reward:
    velocity: 12.5
    alive: 0.025
    reverse: 0.01
    torque: 0.002
    turn: 0.0555556
    reach: 10.0
  start_jitter_m: 0.03
  physics:
    solver_iterations: 20   # 2x faster than the default 100; evaluation uses the default
hyperparams:              # Table I of the paper (trainer.acktr.ACKTR's defaults, spelled out)
  learning_rate: 0.25     # decays linearly to 0 (linear_decay)
  n_steps: 40
  gamma: 0.99
  ent_coef: 0.01
  vf_coef: 0.5
  kl_clip: 0.001
