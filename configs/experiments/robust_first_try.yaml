# Tried, superseded by robust_randomized.yaml: from_scratch.yaml on the `field` profile (the
# policy observes the onboard estimate made from simulated sensors; the motors lag), with the world
# drawn per episode over the robustness suite's quantities (configs/suites/robustness.yaml).
# `ppmc-train --config configs/experiments/robust_first_try.yaml --out runs/clover_ppmc`
# Trained once (as configs/clover_ppmc.yaml, now robust_randomized.yaml, at revision 97d49cb),
# not shipped: behind the policy shipped then on the held-out maps
# (docs/experiments/robust-policy.md).
base: ../from_scratch.yaml
env:
  sim_profile: field
  wheel_friction_range: []          # drawn below instead, over a wider range
  randomize:                        # per episode, uniform; each range covers its suite cell
    wheel_friction: [0.3, 1.25]     # loose regolith (the suite's 0.3) to rubber on rock (1.25)
    mass_scale: [0.9, 1.3]          # payloads: the suite's +25 %, and a lighter build
    com_offset_m: [-0.05, 0.05]     # x and y each: the suite's 5 cm, a payload off centre
    motor_strength: [0.75, 1.0]     # worn or cold motors: the suite's 0.8
    motor_lag_s: [0.03, 0.12]       # field's 50 ms to the suite's 0.1 s and beyond
    latency_s: [0.05, 0.25]         # field's one control period (0.1 s) to the suite's 0.2 s
    sensor_noise_scale: [0.5, 3.5]  # better and worse sensors: the suite's x3
    gravity_m_s2: [1.62, 9.81]      # the Moon (the suite's lunar gravity) to Earth
    fix_outage_s: [1.0, 25.0]       # one outage per episode: the suite's 20 s, and blips
