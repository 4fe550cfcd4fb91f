import pytest
import torch


@pytest.fixture(autouse=True)
def one_thread():
    """Small torch ops on a shared 2-core machine run many times faster on one thread."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)
