"""One torch thread for the policy tests: robust on the shared 2-core machine."""

import pytest


@pytest.fixture(autouse=True)
def _one_thread(one_torch_thread):
    yield
