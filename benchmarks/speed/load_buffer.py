"""What loading a QtOpt model costs in replay buffer (#26, docs/zoo.md "The replay buffer on load").

``rl_zoo3.enjoy`` / ``record_video`` shrink the buffer to 1 on load only for their own list of off-policy
algorithms, which has no ``qtopt``; ``QtOpt.load`` therefore allocates no buffer until the first ``learn()``.
This saves an untrained QtOpt model of the paper's Excavation-v0 protocol (65x84 images,
``buffer_size=250000``) and loads it in fresh processes, alternately with the saved buffer size and with
``buffer_size=1``, printing for each load its CPU and wall-clock time, the peak resident memory of the process
and the bytes of the buffer's observation arrays (none before ``learn()``)::

    python -m benchmarks.speed.load_buffer [--repeats 2]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

LOAD = """
import resource, sys, time
import torch as th
th.set_num_threads(1)
from sb3_qtopt import QtOpt
kwargs = {} if sys.argv[2] == "saved" else {"buffer_size": 1}
wall, cpu = time.perf_counter(), time.process_time()
model = QtOpt.load(sys.argv[1], device="cpu", **kwargs)
wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
buffer = model.replay_buffer
size = 0 if buffer is None else buffer.observations.nbytes + buffer.next_observations.nbytes
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(f"buffer_size={model.buffer_size:>6}: load {cpu:.2f} s CPU, {wall:.2f} s wall; peak RSS {peak:.0f} MB;"
      f" buffer arrays {size / 1e9:.2f} GB" + (" (none allocated before learn())" if buffer is None else ""))
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    import gymnasium as gym

    from sb3_qtopt import QtOpt

    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "qtopt.zip"
        env = gym.make("Excavation-v0")
        QtOpt("CnnPolicy", env, buffer_size=250_000, policy_kwargs=dict(net_arch=[256, 256])).save(path)
        print(f"saved {path.stat().st_size / 1e6:.1f} MB model of the paper's protocol (65x84, buffer_size=250000)")
        for _ in range(args.repeats):
            for how in ("saved", "one"):
                subprocess.run([sys.executable, "-c", LOAD, str(path), how], check=True)


if __name__ == "__main__":
    main()
