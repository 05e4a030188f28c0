# Defaults for every slam_robot (per-robot values come from the world file; the runner
# writes them to <out>/params/robots.yaml). Units: m, rad, s.
/**:
  ros__parameters:
    fusion: exact            # exact | naive | none
    sighting_interval: 10    # rounds between two sightings of the same robot
    resend_interval: 10      # rounds before a conditional request gets a refreshed map
    gate_probability: 0.999  # chi-square gate of detections, 2 dof
    exchange_timeout: 2.0    # s, a silent peer is skipped for that turn
    explore_step: 1.0        # m
