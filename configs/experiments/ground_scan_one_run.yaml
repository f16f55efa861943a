# Does seeing the ground ahead help? field_nominal_reflex_one_run.yaml (the same seed, steps and
# reflex) with the ego-36 layout: ego-21 plus 15 heights of the ground in a fan ahead of the rover
# from field's terrain sensor (protocols/contract.py). The two runs differ only in the layout.
# `ppmc-train --config configs/experiments/ground_scan_one_run.yaml --out runs/ground_scan_one_run`
base: field_nominal_reflex_one_run.yaml
env:
  layout: ego-36
