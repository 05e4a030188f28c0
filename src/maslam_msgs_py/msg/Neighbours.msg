# Robots inside this robot's radio range in this turn.
std_msgs/Header header
int64 robot_id
int64 round
int64[] robot_ids          # ids of robots within radio range, ascending
