# The thesis's numbers, for reproduction only: the arm cannot be held by the muscle
# (statics.reachable_range raises InfeasibleParams). SI units; coefficients lowest power first.
name: thesis
description: Thesis geometry and arm (section 3.2.2, Appendix F) with the fitted thesis muscle; infeasible.

valve:
  taps: 256
  wiper_full_scale: 5.0
  current_at_zero_volts: 0.004
  current_per_volt: 0.0028
  regulator_current_min: 0.004
  regulator_current_max: 0.020
  regulator_pressure_max: 800000.0
  max_pressure: 600000.0

regulator:                           # not in the thesis; same regulator as rig_default
  time_constant: 0.05
  slew_rate: 2.0e+6

hall:
  coefficients: [-0.0625, 0.025]
sensor_noise_std: 0.0

geometry:                            # thesis section 3.2.2: a = 0.04, b = 0.40, l = 0.40 m
  a: 0.04
  b: 0.40
  rest_length: 0.40                  # theta = 87 deg at rest; l_min = b - a: only 4 cm of contraction fit

muscle:                              # the same fitted muscle as rig_default (Tables 5.1-5.5)
  nominal_length: 0.20
  stroke: 0.05
  free_contraction_cm: [0.0, 0.0, 0.200503, 0.004602, -0.003337]
  compliance_cm_per_N: [0.0, 0.0, 0.00153, -0.000216]
  stretch_compliance: 5.0e-6
  slack_force: 0.5
  force_gain: 1.0
  stiffness_inflation: [27.10, 10.9, 1.6]
  stiffness_deflation: [47.23, 20.7, 3.6]
  damping_inflation: [12.60, 1.30, 0.04]
  damping_deflation: [14.48, 2.49, 0.12]
  damping_gain: 1.0
  blend_pressure_rate: 1.0e+5
  stop_stiffness: 2.0e+5
  stop_damping: 1000.0

arm:                                 # thesis: M = 5 kg at L = 0.6 m ("M g L"), I = M L^2 / 2 = 0.9
  forearm_mass: 5.0
  forearm_length: 0.60
  com_distance: 0.60                 # the thesis's torque M g L puts the mass at L
  forearm_inertia: 1.8               # kg m^2: the thesis's M L^2/2 = 0.9 is below the point-mass M L^2
  joint_damping: 0.0                 # the thesis has no joint damping
  gravity: 9.80665
