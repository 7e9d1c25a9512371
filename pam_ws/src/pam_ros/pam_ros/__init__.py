"""ROS-side helpers shared by the PAM nodes: message builders, diagnostics, node start-up and shutdown."""
