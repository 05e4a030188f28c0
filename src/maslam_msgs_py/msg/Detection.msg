# One detected object, as seen by the robot's sensor.
# Offset from the robot to the object's point in world-aligned axes
# (compass assumption: every robot knows the global heading).

uint8 KIND_LANDMARK=0
uint8 KIND_ROBOT=1

uint8 kind          # KIND_LANDMARK or KIND_ROBOT
int64 id            # landmark id (> 0) from the oracle, or the seen robot's id
bool unique         # landmark is recognisable by every robot (world file `unique: true`)
float64 dx          # m, object x minus robot x, world-aligned axes
float64 dy          # m, object y minus robot y, world-aligned axes
# Shape of the object, known from recognition (exact; only its position is uncertain):
# circle: radius > 0 and half_extent = 0; segment: radius = 0 and the segment is
# point +- (half_extent_x, half_extent_y); robot: radius = robot radius.
float64 radius          # m
float64 half_extent_x   # m
float64 half_extent_y   # m
