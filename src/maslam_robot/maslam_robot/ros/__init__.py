"""ROS 2 adapters of maslam_robot: nodes and message conversions. Everything here may import
rclpy; nothing outside this subpackage does."""
