"""Physics against analytic results and against LAMMPS."""
