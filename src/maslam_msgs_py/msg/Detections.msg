# Everything one robot's sensor returned in one turn.
std_msgs/Header header     # frame_id: robot<id>/base_link (axes world-aligned)
int64 robot_id             # who sensed
int64 round                # testbed round number
float64 sigma              # m, std of the noise on dx and dy (per axis)
bool bumped                # bump sensor: this robot's previous move was stopped by
                           # contact (how far it got is not reported)
Detection[] detections
