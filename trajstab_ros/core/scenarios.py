"""The seed's presets (q1, q1_fast, q2, q3) as per-node ROS parameter sets."""
