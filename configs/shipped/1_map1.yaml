# Stage 1 of the shipped policy: PPO from random weights on Map 1, goals relative to the rover
# (layout ego-20). `ppmc-train --config configs/shipped/1_map1.yaml --out runs/clover_ppo`
algo: ppo
seed: 1
total_timesteps: 1500000
n_envs: 8
net_arch: [80, 80, 80, 80, 80]   # the paper's 5 x 80 network
activation: tanh
normalize_reward: true
checkpoint_every_steps: 50000
eval_every_steps: 100000
eval_cases: ["1", "2", "3", "4"]
eval_trials: 1
env:
  sim_profile: paper   # the exact state and ideal motors: these stages ran before the profiles
  map: "1"
  layout: ego-20
  num_waypoints: 2
  perimeter_half_m: 5.0
  reach_box_m: [0.5, 0.5]
  time_limit_s: 100.0
  time_extension_s: 100.0
  reward:            # eq. 2 of the paper, plus a bonus per reached waypoint
    velocity: 12.5
    alive: 0.025
    reverse: 0.01
    torque: 0.002
    turn: 0.0555556
    reach: 10.0      # tuned
  start_jitter_m: 0.03
  physics:
    solver_iterations: 20   # tuned: 2x faster than the default 100; evaluation uses the default
hyperparams:
  learning_rate: lin_3e-4   # decays linearly to 0
  n_steps: 512
  batch_size: 512
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  max_grad_norm: 0.5
