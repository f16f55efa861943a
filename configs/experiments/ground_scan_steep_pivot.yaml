# ground_scan_steep.yaml (ego-36, the steep-ground term, the same seed, steps and reflex) with
# the stall recovery's pivot trigger and turn toward the goal in the run's own recovery, so the
# recovery it trains with is the one it is exported with; the runs differ only there. Added to
# the finished ground_scan_steep run, the two options scored 243 of the 252 held-out trials
# against 234 (docs/experiments/robust-policy.md, "A pivot that does not turn"); this run scored
# 245, then 243 of 252 new selection trials: it is the shipped policy, and clover_ppmc.yaml is
# this recipe.
# `ppmc-train --config configs/experiments/ground_scan_steep_pivot.yaml --out runs/ground_scan_steep_pivot`
base: ground_scan_steep.yaml
env:
  recovery:
    pivot_trigger_s: 1.0
    turn_toward_goal: true
