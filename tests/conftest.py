"""Suite-wide fixtures."""

import pytest


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """Tests in this process run torch on one thread: on a shared 2-core machine, 2 OpenMP threads are
    several times slower. (Servers started as subprocesses choose their own threads.)"""
    try:
        import torch
    except ImportError:  # the client package's tests need no torch
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
