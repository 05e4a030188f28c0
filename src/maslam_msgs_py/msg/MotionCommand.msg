# One motion command: either turn in place or drive straight, never both (paper 3.2.2).
uint8 NONE=0
uint8 MOVE=1
uint8 TURN=2

uint8 kind
float64 amount             # m for MOVE (>= 0), rad for TURN (counter-clockwise positive)
