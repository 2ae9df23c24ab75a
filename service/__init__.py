"""Inference service: model store, batcher, HTTP and Zenoh transports."""

import os

# Before torch loads its OpenMP runtime: by default OpenMP threads spin while they wait for work.
# In this service they wait beside the preprocessing thread and the HTTP/Zenoh I/O, and on a 2-core
# machine the spinning starves them. bench/omp_wait_policy.py, 2 torch threads: spinning, a forward
# takes 16.7 ms alone but 54 ms beside a preprocessing loop (150-210 ms when other jobs also ran);
# PASSIVE, 31.6 ms alone and 35.9 ms beside it, 2.7x the forwards per second
# (bench/results/omp_wait_policy.json). An explicit OMP_WAIT_POLICY in the environment wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
