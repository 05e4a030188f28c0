"""MASLAM robot: EKF-SLAM filter, map fusion, exploration
(pure numpy/shapely) and the slam_robot node."""
