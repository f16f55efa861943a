# From scratch in 30 minutes (model card, "Ninth try"): clover_ppo_scratch30.yaml's recipe (the
# rollout workers, the low-noise phase from 1 000 000 steps, the roughest random maps) with the
# fifth try's 10 ms physics step and the seventh try's stall recovery (a 2.5 s back-up, a 1 s
# pivot) in training, and the ninth try's recovery in the exported policy's contract: that one
# plus the progress watch (20 s), the stuck trigger (1 s of StallClock's stall) and the mirrored
# maneuver (after 0.5 s of stall). Training is deterministic for a seed.
# `ppmc-train --config configs/clover_ppo_scratch30_10ms.yaml --out runs/clover_ppo_scratch30_10ms`
# `python benchmarks/time_to_360.py runs/clover_ppo_scratch30_10ms --from-steps 1050000 --recovery \
#   '{"maneuvers": [[[-1, -1, 2.5], [-1, 1, 1]]], "progress_window_s": 20, "stuck_trigger_s": 1, "mirror_stalled_s": 0.5}'`
# Measured: the 1 050 000-step checkpoint scores 360/360, written at 24.0 and 13.6 min (the EPYC
# VM on a slow and a fast day; the same weights). With the ninth try's recovery in training too:
# no checkpoint 360/360 (all 8 first fail Map 3 case 4 trial seed 0).
algo: ppo
seed: 16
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
  recovery:          # the seventh try's: back up 2.5 s, then pivot 1 s (protocols/recovery.py)
    maneuvers: [[[-1.0, -1.0, 2.5], [-1.0, 1.0, 1.0]]]
  wheel_friction_range: [0.5, 1.25]   # per episode; model selection: physics.wheel_friction
  physics:
    solver_iterations: 20   # 2x faster than the default 100; evaluation uses the default
    physics_dt_s: 0.01      # the fifth try's 10 ms step (evaluation uses the paper's 5 ms)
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
