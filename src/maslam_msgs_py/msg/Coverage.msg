# Area one robot has seen first hand (paper 3.4), as polygons in the frame of the map
# it travels with (the sender's own frame), world-aligned axes, m.
# Polygon p has rings polygon_starts[p] .. polygon_starts[p+1]-1 (first ring: exterior,
# others: holes); ring r has vertices ring_starts[r] .. ring_starts[r+1]-1 of coords
# (x0, y0, x1, y1, ...).
int64 source_robot_id      # whose sensors saw it
int64 version              # round of the snapshot
float64[] coords
int64[] ring_starts
int64[] polygon_starts
