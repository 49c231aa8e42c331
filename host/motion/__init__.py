"""Motion: what the arm should do. Trajectories in the tool's space, the QP IK (eq. 2) that
turns them into joint setpoints, and the arm's reach. The lowest layer of host/, with report
and wire: it imports nothing of host/ outside itself."""
