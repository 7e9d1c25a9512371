# A second build of rig_default's design: every changed value differs by what another muscle,
# valve and forearm of the same parts could show. Nothing in the project is tuned to it: it is
# the "rig whose parameters nobody told the project" for trying `pam identify` on the sim:
#   pam run pam_sim sim --ros-args -p params_file:=second_build -p sensor_noise:=0.003
#   pam identify run -o runs/second_build && pam identify fit runs/second_build -o second_build_fit.yaml
# Changed from rig_default (marked CHANGED): free contraction -8 %, compliance +15 %, force gain
# 0.9, the inflation/deflation stiffness difference doubled, muscle damping +20 %, forearm
# +20 % mass and +29 % inertia, joint damping 0.14, regulator lag 65 ms and slew 16 bar/s,
# Hall zero 0.2 mm off (seen only through virtual_pic + a driver on rig_default's calibration).
name: second_build
description: rig_default's design built a second time; several parameters differ at once.

valve:
  taps: 256
  wiper_full_scale: 5.0
  current_at_zero_volts: 0.004
  current_per_volt: 0.0028
  regulator_current_min: 0.004
  regulator_current_max: 0.020
  regulator_pressure_max: 800000.0
  max_pressure: 600000.0

regulator:
  time_constant: 0.065               # CHANGED (0.05)
  slew_rate: 1.6e+6                  # CHANGED (2.0e6)

hall:
  coefficients: [-0.0627, 0.025]     # CHANGED zero (-0.0625)
sensor_noise_std: 0.0

geometry:
  a: 0.05
  b: 0.30
  rest_length: 0.312585

muscle:
  nominal_length: 0.20
  stroke: 0.05
  free_contraction_cm: [0.0, 0.0, 0.184463, 0.004234, -0.00307]    # CHANGED: 0.92 x rig_default
  compliance_cm_per_N: [0.0, 0.0, 0.001759, -0.000248]             # CHANGED: 1.15 x rig_default
  stretch_compliance: 5.0e-6
  slack_force: 0.5
  force_gain: 0.9                    # CHANGED (1.0)
  stiffness_inflation: [17.035, 6.0, 0.6]      # CHANGED: mean -+ 2 x Lilly's half difference
  stiffness_deflation: [57.295, 25.6, 4.6]     # CHANGED
  damping_inflation: [12.60, 1.30, 0.04]
  damping_deflation: [14.48, 2.49, 0.12]
  damping_gain: 1.2                  # CHANGED (1.0)
  blend_pressure_rate: 1.0e+5
  stop_stiffness: 2.0e+5
  stop_damping: 1000.0

arm:
  forearm_mass: 0.72                 # CHANGED (0.6)
  forearm_length: 0.30
  com_distance: 0.10
  forearm_inertia: 0.0135            # CHANGED (0.0105)
  joint_damping: 0.14                # CHANGED (0.1)
  gravity: 9.80665
