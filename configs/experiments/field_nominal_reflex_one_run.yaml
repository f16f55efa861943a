# field_nominal_reflex.yaml's two runs in one, from random weights: field_nominal.yaml with the
# stall reflex fitted into the run's own weights at 1 000 000 steps (where the ablation's run
# ended), then 300 000 steps of RL as in the reflex stage.
# `ppmc-train --config configs/experiments/field_nominal_reflex_one_run.yaml --out runs/fnr_one_run`
base: field_nominal.yaml
total_timesteps: 1300000
stall_reflex: {action: [-1.0, -1.0], after_s: 1.0, keep_below_s: 0.3, steps: 2000, at_steps: 1000000}
