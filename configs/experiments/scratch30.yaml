# From scratch in 30 minutes: the recipe of clover_ppo_scratch.yaml with the rollout workers
# (about 1.5-2x the training throughput, so 1 400 000 steps in the budget), from 1 000 000 steps
# on the low-noise phase (action std 0.1) that the shipped weights got in stages 5-7, and the
# roughest random maps to train on.
# `ppmc-train --config configs/clover_ppo_scratch30.yaml --out runs/clover_ppo_scratch30`
# Measured (models/clover_ppmc.md, "From scratch in 30 minutes"): 20.8 min, 356/360 on the
# test; repeated on a 2x slower VM, 50.8 min, and no checkpoint from 1 050 000 steps on scored
# 360/360. On the earlier maps (random:134-197): 25.2 min, 355/360; with the phase from 600 000
# or 1 200 000 steps, or 1 600 000 steps in all, worse (155 of 178 trials; 340/360; 335/360).
# A 10 ms physics step in training (physics_dt_s: 0.01, revision 8c5dfae): 1.55x faster, and no
# checkpoint 360/360 in six runs either (seeds 12-17; model card, "Fifth try"), nor with the
# 5 ms step back from 1 000 000 steps on ("Sixth try"), nor with the 10 ms step and a 2.5 s
# back-up in the stall recovery ("Seventh try"), nor with a progress watch added at export
# ("Eighth try"). clover_ppo_scratch30_10ms.yaml, the ninth try, does.
algo: ppo
seed: 12
total_timesteps: 1400000
n_envs: 8
rollout_workers: 2     # whole rollouts in 2 worker processes (trainer.rollouts)
low_noise_from_steps: 1000000   # then the action std is 0.1: the low-noise phase of stages 5-7
low_noise_std: 0.1
# the six roughest random maps of seeds 200-19999 (RMS slope 0.2155-0.2174; Map 3 is 0.22)
train_maps: ["1", "1", "random:1988", "random:8061", "random:16878", "random:4024", "random:13399", "random:11892"]
eval_maps: ["1", "random:189"]
net_arch: [80, 80, 80, 80, 80]   # the paper's 5 x 80 network
activation: tanh
normalize_reward: true
checkpoint_every_steps: 50000
eval_every_steps: 350000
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
  recovery: {}       # the default stall recovery (protocols/recovery.py)
  wheel_friction_range: [0.5, 1.25]   # per episode; model selection: physics.wheel_friction
  physics:
    solver_iterations: 20   # 2x faster than the default 100; evaluation uses the default
hyperparams:
  learning_rate: lin_3e-4
  n_steps: 512
  batch_size: 512
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  max_grad_norm: 0.5
