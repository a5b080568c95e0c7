"""The benchmark command, python -m dempar.bench, and its reports."""
