# The robustness suite: the evaluation protocol (the paper's four cases on each map, --trials N
# per case and map) under one world per cell. `ppmc-eval MODEL --suite robustness --out DIR`.
# A cell is a profile (default field) and perturbations of it (the keys of ppmc-sim --perturb;
# docs/design.md, "Sensors, the state estimator and the motors").
maps: ["1", "2", "3"]
cells:
  field: {}                                        # nominal
  friction_0.3: {perturb: {wheel_friction: 0.3}}   # loose regolith
  friction_1.2: {perturb: {wheel_friction: 1.2}}   # rubber on rock
  payload_+25%: {perturb: {mass_scale: 1.25}}
  com_5cm_forward: {perturb: {com_offset_m: [0.05, 0.0]}}
  motor_strength_0.8: {perturb: {motor_strength: 0.8}}   # of the paper's 200 N m: never binds
  # The torque that binds: 0.8 of a motor sized to the wheels' grip, friction 0.5 x the rover's
  # weight x the wheel radius / 4 = 0.92 N m a wheel (the paper's 200 N m is over 200 times that,
  # and its 0.8 changes no trial).
  motor_torque_0.74Nm: {perturb: {motor_strength: 0.00368}}
  motor_lag_0.1s: {perturb: {motor_lag_s: 0.1}}
  latency_0.2s: {perturb: {latency_s: 0.2}}
  sensor_noise_x3: {perturb: {sensor_noise_scale: 3.0}}
  fix_outage_20s: {perturb: {fix_outage_s: [30.0, 50.0]}}   # mid-leg on every case
  lunar_gravity: {perturb: {gravity_m_s2: 1.62}}            # field's sensors on the Moon
  lunar: {profile: lunar}
  combined:                                        # the moderate ones at once
    perturb:
      wheel_friction: 0.4
      mass_scale: 1.15
      com_offset_m: [0.03, 0.0]
      motor_strength: 0.9          # never binds, as motor_strength_0.8
      motor_lag_s: 0.08
      latency_s: 0.15
      sensor_noise_scale: 2.0
