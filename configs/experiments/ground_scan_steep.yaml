# Teaching the scan what to avoid, by reward: ground_scan_one_run.yaml (ego-36, the same seed,
# steps and reflex) with a penalty for the ground under the rover beyond a slope of 0.4. A wheel
# at friction mu climbs a slope of at most mu, and the stalls of every field policy end on slopes
# of 0.43-0.62 (docs/experiments/robust-policy.md): the fail penalty comes once, after the
# stall, while this one comes on every step on such ground, where the scan shows it. At slope
# 0.5, field's friction, a step costs 2: 80 % of what full speed toward the goal earns
# (12.5 x 0.2 m/s). The two runs differ only in this term.
# `ppmc-train --config configs/experiments/ground_scan_steep.yaml --out runs/ground_scan_steep`
base: ground_scan_one_run.yaml
env:
  reward:
    steep: 20.0
