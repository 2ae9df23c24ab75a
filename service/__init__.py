"""Inference service: model store, batcher, HTTP and Zenoh transports."""

import os

# Before torch loads its OpenMP runtime: by default OpenMP threads spin while they wait for work.
# In this service they wait beside the preprocessing threads and the HTTP/Zenoh I/O, and on a
# 2-core machine the spinning starves them: a forward that takes 18 ms alone took 150-210 ms next
# to a preprocessing loop; with PASSIVE it takes 31 ms alone and 36 ms beside it
# (bench/omp_wait_policy.py). An explicit OMP_WAIT_POLICY in the environment wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
