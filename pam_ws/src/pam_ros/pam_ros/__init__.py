"""ROS-side helpers of the PAM nodes: messages, diagnostics, parameters, start-up, shutdown."""
