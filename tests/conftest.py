"""Shared pytest setup."""

import pytest
import torch


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """One intra-op thread: on 2-core machines torch's default pool makes small networks ~10x slower."""
    torch.set_num_threads(1)
    yield
