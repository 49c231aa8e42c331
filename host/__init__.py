"""tvude.host: the host runtime, in rooms by layer (each imports only from those below it):

  motion, wire, report   trajectories and the IK; the link and the bus; metrics and plot style
  sim                    the core and the plant on the host, the co-simulation, the bench
  rig                    the real firmware in the loop, the SIL service, the python-can plugin
  run                    the control script: tasks, supervisor, collision calibration, run log
  study                  the paper's experiments, figures, seeds, sweep, fault matrix
  cli                    the `tvude` command

docs/architecture.md draws the flow."""
