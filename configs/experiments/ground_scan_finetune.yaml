# The ground scan on the paper policy's weights (models/clover_ppmc_paper.onnx, shipped before):
# its actor given the ego-36 layout (the scan's 15 inputs start at zero weight, so it starts as
# that policy), a fresh critic trained alone at first, then RL as in its last stages, on the
# `field` profile.
# ground_scan_finetune_control.yaml is the same run with ego-21, to tell the scan from the RL.
# `ppmc-train --config configs/experiments/ground_scan_finetune.yaml --out runs/ground_scan_finetune`
# `ppmc-export runs/ground_scan_finetune/final_model.zip --out runs/ground_scan_finetune.onnx --recovery`
# (trained without the stall recovery, as the shipped stages were; exported with it, as they were)
base: ../shipped/6_stall_clock.yaml
seed: 9
total_timesteps: 600000
init_from: models/clover_ppmc_paper.onnx
eval_every_steps: 300000
env:
  layout: ego-36
  sim_profile: field
