# ground_scan_finetune.yaml without the scan (ego-21): what the same RL on `field` does alone.
# `ppmc-train --config configs/experiments/ground_scan_finetune_control.yaml --out runs/ground_scan_finetune_control`
base: ground_scan_finetune.yaml
env:
  layout: ego-21
