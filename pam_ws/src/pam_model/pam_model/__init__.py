"""Physics, fitted data and control maths of the PAM biceps rig (pure Python, no ROS)."""
