"""Input and output: rosbag2 bags, CDR, topic names, atomic writes (no rclpy)."""
