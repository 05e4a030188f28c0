"""MASLAM testbed: world model, simulator (pure) and the testbed node, runner and CLI."""
