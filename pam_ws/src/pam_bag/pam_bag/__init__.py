"""MCAP recording, playback and inspection in the rosbag2 'ros2' profile."""
