"""
The Foxglove bridge: a live WebSocket view of the graph.

``pam bridge``, or ``ros2 run pam_bridge bridge``.

Pure parts (no rclpy): ``protocol`` (the wire format), ``feeds`` (queues between threads),
``scene`` (what the 3D panel draws), ``settings``, ``auth`` (the handshake's token),
``hints`` (what is printed at start). ROS parts: ``node``, ``taker``, ``parameters``,
``arm``; the WebSocket side: ``server``.
"""
