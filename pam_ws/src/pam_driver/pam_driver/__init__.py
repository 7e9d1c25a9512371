"""Serial bridge between the rig's PIC16F877A and ROS 2 topics."""
