"""Sim: the controller and the plant on the host. The generated core as a shared library, the
plant FMU, the co-simulation loop (in C, with its Python oracle) and the bench every run of
the paper's scenarios starts from. Above motion, wire and report."""
