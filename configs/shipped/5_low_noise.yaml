# Stage 5: fine-tune stage 4 (configs/clover_ppo_friction.yaml) with the policy's action noise
# cut from the std of about 0.5 it had learned to 0.1. The deterministic policy's failures are
# stalls that noise of that size breaks (pivot turns resting on two diagonal wheels), so with
# 0.5 the training hardly ever met them and the fail penalty could not teach it to avoid them.
# Same maps, reward, friction randomization and model selection as stage 4.
# `ppmc-train --config configs/clover_ppo_lownoise.yaml --out runs/clover_ppo_lownoise`
# (the shipped run: 400 000 steps, then --resume with total_timesteps raised to 800 000; its
# last model is shipped, chosen over the best one on held-out maps: models/clover_ppmc.md)
algo: ppo
seed: 5
total_timesteps: 800000
init_from: runs/clover_ppo_friction/best_model.zip
init_action_std: 0.1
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
  layout: ego-20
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
