"""Test configuration shared by all test modules."""

import os
import random
import sys

import pytest

# The tests use tiny networks, for which one thread is fastest; with two threads on a busy 2-core
# machine every small op waits for a descheduled thread (5x slower measured). Set before torch is
# imported so that it also holds for the RL Zoo subprocesses the end-to-end tests start.
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import numpy as np  # after the thread settings, which numpy's BLAS reads at import


@pytest.fixture(autouse=True)
def _same_global_rng_state_for_every_test():
    """Every test starts from the same global RNG state, whichever tests ran before it.

    This is a safety net only: every randomized test seeds what it draws itself (its own generators,
    seeded models, spaces and env resets) and must pass under any seed; torch is seeded only if a test
    module imported it (importing it here would slow down the test modules that do not need it).
    """
    random.seed(0)
    np.random.seed(0)  # noqa: NPY002
    if "torch" in sys.modules:
        sys.modules["torch"].manual_seed(0)
