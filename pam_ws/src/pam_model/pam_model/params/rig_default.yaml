# Default rig: the thesis's muscle, valve chain and sensor on a forearm the muscle can
# actually lift (the thesis's 5 kg on 0.6 m cannot be held: see thesis.yaml).
# SI units throughout; coefficients carry their units in their names (lowest power first).
# Each deviation from the thesis is marked "DEVIATION".
name: rig_default
description: Feasible lab rig, thesis muscle/valve/sensor, light forearm with its centre of mass near the elbow.

valve:                               # thesis hardware (section 2.2, 2.4; interfaces.md defaults)
  taps: 256
  wiper_full_scale: 5.0              # V
  current_at_zero_volts: 0.004       # A
  current_per_volt: 0.0028           # A/V  (4..18 mA over 0..5 V)
  regulator_current_min: 0.004       # A  (0 bar)
  regulator_current_max: 0.020       # A  (8 bar)
  regulator_pressure_max: 800000.0   # Pa (8 bar)
  max_pressure: 600000.0             # Pa (6 bar, the muscle's rating)

regulator:
  # Not given by the thesis. A proportional pressure regulator feeding a ~30 cm^3 muscle
  # responds in tens of ms (50-100 ms typical); first-order lag tau = 50 ms and a flow-limited
  # slew of 20 bar/s (0 -> 6 bar in 0.3 s). The lag is the rig's main bandwidth limit (~3 Hz).
  time_constant: 0.05                # s
  slew_rate: 2.0e+6                   # Pa/s (20 bar/s)

hall:
  coefficients: [-0.0625, 0.025]     # m, m/V: 2.5 V relaxed, 4.5 V at 5 cm (interfaces.md default)
sensor_noise_std: 0.0                # V; nodes add noise by parameter

geometry:
  # DEVIATION: thesis a = 0.04, b = 0.40, l = 0.40 cannot contract 5 cm (l_min = b - a = 0.36 m)
  # and sits at 87 deg at rest. Here theta = 100 deg at rest (forearm just below horizontal),
  # 38 deg at the full 5 cm stroke; moment arm 3.5..5.0 cm.
  a: 0.05                            # m, elbow to the muscle's forearm insertion
  b: 0.30                            # m, elbow to the muscle's origin on the upper arm
  rest_length: 0.312585              # m, P-Q distance at zero contraction (theta = 100 deg)

muscle:
  nominal_length: 0.20               # m (Festo-style, thesis section 3.1)
  stroke: 0.05                       # m, 25 % of 20 cm; a soft stop beyond it
  # Static map fitted to Tables 5.1-5.5 (pam_model.muscle_fit; P in bar, results in cm, cm/N):
  # x_free(P) = unloaded contraction, s(P) = pressure-dependent compliance.
  # RMS contraction error 0.83 mm over the 35 table points (max 2.4 mm).
  free_contraction_cm: [0.0, 0.0, 0.200503, 0.004602, -0.003337]
  compliance_cm_per_N: [0.0, 0.0, 0.00153, -0.000216]
  # Not identifiable from the tables (each load's 0-bar row is its zero reference): the braid
  # at rest length is nearly inextensible, 2e5 N/m (10 kg stretches it 0.5 mm).
  stretch_compliance: 5.0e-6         # m/N
  slack_force: 0.5                   # N, smoothing of the slack transition (the muscle cannot push)
  force_gain: 1.0
  # Lilly's passive terms, eqs. 1.2-1.3, arguments x in cm and |xdot| in cm/s.
  # Units chosen: K in N/m, B in N s/m (N/cm would give 370 N at 3.9 cm, above the measured
  # net force, and an active force rising with contraction, which is unphysical).
  stiffness_inflation: [27.10, 10.9, 1.6]
  stiffness_deflation: [47.23, 20.7, 3.6]
  damping_inflation: [12.60, 1.30, 0.04]
  damping_deflation: [14.48, 2.49, 0.12]
  damping_gain: 1.0
  blend_pressure_rate: 1.0e+5        # Pa/s (1 bar/s), width of the inflation/deflation switch on dP/dt
  stop_stiffness: 2.0e+5              # N/m beyond the stroke
  stop_damping: 1000.0               # N s/m inside either end stop

arm:
  # DEVIATION: thesis M = 5 kg at L = 0.6 m needs 360-730 N, beyond the muscle. A lab forearm:
  # 0.6 kg aluminium bar 0.30 m long with its bearing hub at the elbow, centre of mass at 0.10 m,
  # I = m L^2/12 + m d_c^2 = 0.0105 kg m^2 (bar about its centre of mass, shifted to the elbow).
  forearm_mass: 0.6                  # kg
  forearm_length: 0.30               # m, elbow to the payload point
  com_distance: 0.10                 # m
  forearm_inertia: 0.0105            # kg m^2 about the elbow
  # Not in the thesis: bearing and cable losses. With Lilly's B alone (~13 N s/m at the muscle,
  # 0.03 N m s/rad at the joint) the arm rings at zeta ~0.03. 0.1 N m s/rad gives (linearised)
  # zeta 0.07..0.15, f_n 15..6.7 Hz over 0.3..3.5 cm: damped, not overdamped.
  # Upper bound: the single muscle cannot push, gravity alone extends the arm; with 0.5 N m s/rad
  # the damping torque of a 1 Hz, 1 cm sine would exceed gravity's 0.57 N m (feedforward -> 0 bar).
  joint_damping: 0.1                 # N m s/rad
  gravity: 9.80665                   # m/s^2
