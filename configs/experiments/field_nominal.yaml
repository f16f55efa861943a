# An ablation of robust_randomized.yaml: the same recipe on the nominal `field` world, with
# nothing drawn per episode (no domain randomization; wheel friction physics.wheel_friction), to
# tell what the randomization costs on the nominal world from what the field sensing does.
# 1 000 000 steps. `ppmc-train --config configs/experiments/field_nominal.yaml --out runs/field_nominal`
base: robust_randomized.yaml
total_timesteps: 1000000
map_randomize: !replace {}
env:
  randomize: !replace {}
