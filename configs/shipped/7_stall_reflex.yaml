# Stage 7, the shipped policy's weights: stage 6 with a stall reflex fitted into its weights
# (back up once stalled 1 s; trainer/reflex.py), then RL as in stage 6. Needs stage 6's run
# folder. `ppmc-train --config configs/shipped/7_stall_reflex.yaml --out runs/clover_ppo_reflex`
# `ppmc-export runs/clover_ppo_reflex/final_model.zip --out models/clover_ppmc.onnx --recovery`
base: 6_stall_clock.yaml
seed: 7
total_timesteps: 300000
init_from: runs/clover_ppo_stallclock/final_model.zip
critic_warmup_steps: 0   # the critic comes with the weights
stall_reflex: {action: [-1.0, -1.0], after_s: 1.0, keep_below_s: 0.3, steps: 2000}
