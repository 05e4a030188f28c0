# A robot's EKF-SLAM state (x, P and the list of entry ids), in its own frame:
# origin at its true start, world-aligned axes (REP-103: m, rad).
#
# Layout of x (length n = 3 + 2 m):
#   x[0:3]            robot pose (x, y, heading)
#   x[3+2i : 5+2i]    2-D point of entry i, whose id is ids[i] and kind kinds[i]
# covariance is P, n by n, row-major (float64[n*n]).

uint8 KIND_LANDMARK=0
uint8 KIND_UNIQUE_LANDMARK=1
uint8 KIND_ORIGIN=2        # origin of robot -id (own origin included)
uint8 KIND_SIGHTING=3      # a robot's position at one round (robot-robot sighting)

std_msgs/Header header     # frame_id: robot<id>/map
int64 robot_id             # whose sensors built this map
int64 version              # increases whenever the map changes
int64[] ids
uint8[] kinds
float64[] x
float64[] covariance
float64[] shapes           # 3 per entry: radius, half_extent_x, half_extent_y (see Detection)
