"""Inference service: model store, batcher, HTTP and Zenoh transports."""
