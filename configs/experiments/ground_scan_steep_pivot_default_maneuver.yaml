# The shipped recipe (ground_scan_steep_pivot.yaml) with the stall recovery's default maneuver,
# back up 1 s then pivot 0.5 s (protocols/recovery.py), in training and in the export, instead
# of the 2.5 s / 1 s one it inherits from from_scratch.yaml, which was picked on failed trials of
# the paper's test (docs/experiments/from-scratch.md, "Seventh try"). The two runs differ only
# in the maneuver. Decided on held-out trials (robust-policy.md, "The maneuver, chosen on
# held-out trials"): 235 of 252 selection trials against 235, then 93 of 108 on the second
# held-out set against 98, so the shipped maneuver stays.
# `ppmc-train --config configs/experiments/ground_scan_steep_pivot_default_maneuver.yaml --out runs/gssp_default_maneuver`
base: ground_scan_steep_pivot.yaml
env:
  recovery:
    maneuvers: [[[-1.0, -1.0, 1.0], [-1.0, 1.0, 0.5]]]
