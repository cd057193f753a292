import os
import pytest
import torch

# the machine has 2 cores and the tests are small: one thread avoids oversubscription
torch.set_num_threads(int(os.environ.get("TORCHCRACK_TEST_THREADS", "1")))


@pytest.fixture(scope="session")
def small_lattice():
    from torchcrack import make_lattice
    return make_lattice("random", 12, 6.0, 0.5, 3)
