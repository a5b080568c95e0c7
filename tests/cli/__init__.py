"""The command line: python -m dempar run / plot / export-lammps."""
