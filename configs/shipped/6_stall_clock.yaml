# Stage 6: the stage-5 policy (models/clover_ppmc_ego20.onnx, the ego-20 policy shipped before)
# given the ego-21 layout: ego-20 plus the StallClock, how long it has been driven without
# moving. Its weights start as stage 5's with a zero column for the new input, so it first acts
# exactly as stage 5 did; only the actor survives the export, so the critic learns alone for the
# first 50 000 steps. Otherwise stage 5's settings (std 0.1, same maps, reward, friction).
# `ppmc-train --config configs/clover_ppo_stallclock.yaml --out runs/clover_ppo_stallclock`
algo: ppo
seed: 6
total_timesteps: 600000
init_from: models/clover_ppmc_ego20.onnx
init_action_std: 0.1
critic_warmup_steps: 50000
n_envs: 8
train_maps: ["1", "1", "random:195", "random:186", "random:134", "random:197", "random:148", "random:156"]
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
