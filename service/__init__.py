"""Inference service: model store, batcher, HTTP and Zenoh transports."""

import os

# Before torch loads its OpenMP runtime: by default OpenMP threads spin while they wait for work.
# In this service they wait beside the preprocessing thread and the HTTP/Zenoh I/O, and on a small
# machine the spinning starves them (bench/omp_wait_policy.py measures it). An explicit
# OMP_WAIT_POLICY in the environment wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
