"""tvude.host: the host runtime — trajectories, IK, co-simulation, experiments, and the CLI."""
