# Defaults of the testbed node. `./maslam run` writes the per-run values (world_file,
# seed, rounds, out_dir) to <out>/params/testbed.yaml.
/testbed:
  ros__parameters:
    world_file: config/worlds/tiny.yaml
    seed: 0
    rounds: 100
    out_dir: runs/latest
    turn_timeout: 10.0       # s, a robot that misses its turn by then is skipped
    startup_timeout: 60.0    # s, wait for every robot's services
    progress: true
