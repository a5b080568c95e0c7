# cython: language_level=3
# The kernels again, compiled with -mavx2 -mno-fma by setup.py: dempar.build loads
# this module instead of dempar._kernels where the CPU has AVX2.  One source, so the
# two builds cannot drift apart; see dempar/build.py for why their results agree bit
# for bit.
include "_kernels.pyx"
