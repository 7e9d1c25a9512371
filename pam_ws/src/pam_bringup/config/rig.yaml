# Parameters of the PAM rig's nodes (ROS 2 parameter file; SI units: Pa, s, m).
#
# Loaded by `ros2 launch pam_bringup rig.launch.py` and `sim.launch.py`, or by hand:
#   pam run pam_sim sim --ros-args --params-file pam_ws/install/pam_bringup/share/pam_bringup/config/rig.yaml
#   ros2 run pam_driver driver --ros-args --params-file $(ros2 pkg prefix pam_bringup)/share/pam_bringup/config/rig.yaml
# The keys are the nodes' own names after `/**/`, rcl's wildcard for "in any namespace", so the
# file applies with or without launch, at the root and under `-r __ns:=/left` alike.
# A parameter left out keeps the node's default (which follows `params_file`).
# To use a calibration fitted by `pam calibrate`, add `calibration: [c0, c1, ...]` under driver.

/**/driver:
  ros__parameters:
    params_file: rig_default     # pam_model parameter set: valve chain, Hall calibration, geometry
    port: /dev/ttyUSB0           # the PIC's serial port (rig.launch.py: port:=...)
    baud: 9600
    protocol: v2                 # v1: seed firmware, stream only; v2: tap commands + frame counter
    max_pressure: 600000.0       # Pa, the muscle's rating; nothing above it reaches the valve
    watchdog_timeout: 0.2        # s without a valid sample -> safe state (tap 0) + ERROR diagnostic
    shutdown_ramp_time: 0.3      # s, ramp to the safe state on SIGINT/SIGTERM

/**/sim:
  ros__parameters:
    params_file: rig_default
    max_pressure: 600000.0       # Pa
    physics_rate: 1000.0         # Hz, integration step 1 ms
    sensor_rate: 500.0           # Hz, /muscle/contraction, /joint_states and /sim/joint_states
    state_rate: 100.0            # Hz, /muscle/pressure and /valve/current_command
    payload: 0.0                 # kg at the forearm tip
    sensor_noise: 0.0            # V, Hall sensor noise std
    publish_clock: false

/**/virtual_pic:
  ros__parameters:
    params_file: rig_default
    link: /tmp/pam_virtual_pic   # symlink to the pty the driver opens as its port
    baud: 9600.0                 # paces the frames as the real link would
    protocol: v2

/**/tracker:
  ros__parameters:
    params_file: rig_default     # the model the feedforward inverts and the feedback is designed on
    max_pressure: 600000.0       # Pa, setpoints are clamped to [0, max_pressure]
    watchdog_timeout: 0.2        # s without a sample -> stop integrating, hold the safe setpoint
    # sensor_rate and latency are not set here: with the sim the node's defaults hold (it
    # measures the rate received; the latency is 1 ms), on the serial rig rig.launch.py and
    # `pam rig` set both from the baud (pam_core.driver.codec.link_figures, their one source).
    reference: sine              # offset + amplitude * sin(2 pi t / period); the node's default is hold
    period: 1.0                  # s
    amplitude: 0.01              # m
    offset: 0.02                 # m
    lead_in: 1.0                 # s: soft (re)start, the reference blended in from the measured contraction
