"""Test configuration shared by all test modules."""

import os

# The tests use tiny networks, for which one thread is fastest; with two threads on a busy 2-core
# machine every small op waits for a descheduled thread (5x slower measured). Set before torch is
# imported so that it also holds for the RL Zoo subprocesses the end-to-end tests start.
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")
