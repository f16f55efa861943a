# The stall reflex stage of the shipped recipe (configs/shipped/7_stall_reflex.yaml) on the
# ablation's weights: field_nominal.yaml trained on the current estimator, a reflex fitted in
# (back up once stalled 1 s), then 300 000 steps of RL as before. Needs that run's folder.
# `ppmc-train --config configs/experiments/field_nominal_reflex.yaml --out runs/field_nominal_reflex`
base: field_nominal.yaml
seed: 7
total_timesteps: 300000
init_from: runs/field_nominal_det/final_model.zip
critic_warmup_steps: 0   # the critic comes with the weights
stall_reflex: {action: [-1.0, -1.0], after_s: 1.0, keep_below_s: 0.3, steps: 2000}
