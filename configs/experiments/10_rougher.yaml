# Stage 10: stage 7 trained on for 300k steps on rougher maps: four of the eight envs on the
# roughest generated maps of seeds 1000-1599 (RMS slope 0.207-0.215, Map 3: 0.220), one on Map 1.
# `ppmc-train --config configs/clover_ppo_rougher.yaml --out runs/clover_ppo_rougher`
algo: ppo
seed: 10
total_timesteps: 300000
init_from: runs/clover_ppo_reflex/final_model.zip
init_action_std: 0.1
n_envs: 8
train_maps: ["1", "random:1311", "random:195", "random:186", "random:1341", "random:1580", "random:1506", "random:134"]
eval_maps: ["1", "random:189"]
net_arch: [80, 80, 80, 80, 80]   # the paper's 5 x 80 network
activation: tanh
normalize_reward: true
checkpoint_every_steps: 50000
eval_every_steps: 50000
eval_cases: ["1", "2", "3", "4"]
eval_trials: 1
env:
  map: "1"
  layout: ego-21
  num_waypoints: 2
  perimeter_half_m: 5.0
  reach_box_m: [0.5, 0.5]
  time_limit_s: 100.0
  time_extension_s: 100.0
  reward:            # eq. 2 of the paper, plus a bonus per reached waypoint and a fail penalty
    velocity: 12.5
    alive: 0.025
    reverse: 0.01
    torque: 0.002
    turn: 0.0555556
    reach: 10.0
    fail: 50.0
  start_jitter_m: 0.03
  stuck_time_s: 2.0
  wheel_friction_range: [0.5, 1.25]   # per episode; model selection: physics.wheel_friction
  physics:
    solver_iterations: 20   # 2x faster than the default 100; evaluation uses the default
hyperparams:
  learning_rate: lin_1e-4
  n_steps: 512
  batch_size: 512
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  max_grad_norm: 0.5
