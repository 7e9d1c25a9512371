"""
Pure cores of the PAM rig nodes: no rclpy here, ever.

- ``pam_core.driver``: the PIC serial protocol, sensing, safety and the driver's core;
- ``pam_core.sim``: the simulator's core, its real-time loop and the emulated PIC;
- ``pam_core.control``: the control library (references, feedforward, feedback,
  observer, PID, ILC, the tracker and its supervision).

Dependency arrows run one way: nodes (pam_driver, pam_sim, pam_controller) ->
pam_core -> pam_model.
"""
