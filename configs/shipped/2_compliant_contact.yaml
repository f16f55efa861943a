# Stage 2 of the shipped policy: stage 1 fine-tuned on the compliant wheel contact, with the stuck
# fail criterion and a penalty on every fail criterion. Needs stage 1's run folder (init_from).
# `ppmc-train --config configs/shipped/2_compliant_contact.yaml --out runs/clover_ppo_ft`
base: 1_map1.yaml
total_timesteps: 400000
init_from: runs/clover_ppo/checkpoints/model_950000_steps.zip
env:
  reward:
    fail: 50.0       # tuned: a penalty on ending in any fail criterion
  stuck_time_s: 2.0  # stalled this long: a fail
hyperparams:
  learning_rate: lin_1e-4   # tuned: fine-tuning
