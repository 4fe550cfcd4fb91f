"""Shared builders for the agent tests: small seeded envs of the easy preset."""

import pytest
import torch


@pytest.fixture(autouse=True)
def _one_thread():
    # Two shared cores: torch's thread pool only adds synchronisation cost for these small batches.
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)
