"""Fixtures every test folder may ask for by name."""

import pytest
import torch


@pytest.fixture
def one_torch_thread():
    """One torch thread for the test: training and rollout tests stay robust on a shared 2-core machine."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
