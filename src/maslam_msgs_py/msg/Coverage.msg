# Areas robots have seen first hand (paper 3.4), as polygons in the frame of the robot
# that sends them (its own frame: origin at its start, world-aligned axes), m.
# Layout as shapely.to_ragged_array: polygon k has rings
# polygon_offsets[k] .. polygon_offsets[k+1]-1 (exterior first, then holes); ring j has
# points ring_offsets[j] .. ring_offsets[j+1]-1 of coords (x0, y0, x1, y1, ...).
int64 version              # the sender's coverage version (the asker's next coverage_since)
int64[] source_ids         # per polygon: whose sensors saw it
int64[] source_views       # none, or per polygon: the newest of its source's views it holds (-1: not known)
int64[] polygon_offsets
int64[] ring_offsets
float64[] coords
