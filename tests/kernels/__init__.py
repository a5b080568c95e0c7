"""The compiled kernels: race-freedom of every method, the two builds, the expert Engine interface."""
