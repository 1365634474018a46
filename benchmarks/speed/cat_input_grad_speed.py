"""Cost of CAT's perturbation gradient (eq. 19) through NatureCNN, with and without the fold input gradient (issue 6).

``grad_d Q(s + d)`` needs the input gradient of every layer of the image network, down to the first
convolution, whose oneDNN backward-data kernel is slow for a single input channel. Interleaved in one
process (``protocol_speed.time_interleaved``), median over repeats of the wall (and the CPU) time, batch
of 1x65x84 images (Excavation-v0):

- ``conv1_input_grad_*``: the input gradient of NatureCNN's first layer alone (8x8, stride 4, 1 -> 32
  channels) by ``aten.convolution_backward`` (oneDNN, the default), with oneDNN switched off (im2col
  path), and as matmul + ``F.fold`` (:class:`sb3_qtopt.common.input_gradients.FoldInputGradConv2d`);
- ``cnn_forward_input_grad_*``: forward of the whole NatureCNN plus the input gradient, as CAT computes
  it, by plain autograd and inside ``FoldInputGradConv2d``.

    python -m benchmarks.speed.cat_input_grad_speed --repeats 15 --output benchmarks/speed/results/cat_input_grad_speed.json
"""

import argparse
import json
import os
import statistics
import warnings
from collections.abc import Callable

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import NatureCNN
from torch.nn import functional as F

from benchmarks.speed.protocol_speed import time_interleaved
from sb3_qtopt.common.input_gradients import FoldInputGradConv2d


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--threads", type=int, default=0)
    parser.add_argument("--output", default="benchmarks/speed/results/cat_input_grad_speed.json")
    args = parser.parse_args()
    if args.threads:
        th.set_num_threads(args.threads)
    th.manual_seed(0)
    cnn = NatureCNN(spaces.Box(0, 255, (1, 65, 84), np.uint8), features_dim=512)
    x = th.rand(args.batch, 1, 65, 84)
    conv1 = cnn.cnn[0]
    assert isinstance(conv1, th.nn.Conv2d)
    grad_out = th.randn_like(conv1(x))
    grad_features = th.randn(args.batch, 512)
    weight = conv1.weight.detach()

    def conv1_backward_data() -> th.Tensor:
        return th.ops.aten.convolution_backward(
            grad_out, x, weight, [weight.shape[0]], [4, 4], [0, 0], [1, 1], False, [0, 0], 1, [True, False, False]
        )[0]

    def conv1_im2col() -> th.Tensor:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the flags warn about Intel GPUs
            with th.backends.mkldnn.flags(enabled=False):
                return conv1_backward_data()

    def conv1_fold() -> th.Tensor:
        columns = th.matmul(weight.reshape(weight.shape[0], -1).t(), grad_out.reshape(args.batch, weight.shape[0], -1))
        return F.fold(columns, (65, 84), (8, 8), stride=4)

    def cnn_input_grad(fold: bool) -> Callable[[], th.Tensor]:
        def run() -> th.Tensor:
            d = th.zeros_like(x).requires_grad_(True)
            with FoldInputGradConv2d(enabled=fold):
                features = cnn(x + d)
            return th.autograd.grad((features * grad_features).sum(), d)[0]

        return run

    cases: dict[str, Callable[[], th.Tensor]] = {
        "conv1_input_grad_onednn": conv1_backward_data,
        "conv1_input_grad_im2col": conv1_im2col,
        "conv1_input_grad_fold": conv1_fold,
        "cnn_forward_input_grad_autograd": cnn_input_grad(False),
        "cnn_forward_input_grad_fold": cnn_input_grad(True),
    }
    reference = conv1_backward_data()
    deviation = {
        name: float((cases[name]() - reference).abs().max() / reference.abs().max())
        for name in ("conv1_input_grad_im2col", "conv1_input_grad_fold")
    }
    full = cases["cnn_forward_input_grad_autograd"]()
    deviation["cnn_forward_input_grad_fold"] = float(
        (cases["cnn_forward_input_grad_fold"]() - full).abs().max() / full.abs().max()
    )
    times = time_interleaved(cases, args.repeats)
    results = {
        "batch": args.batch,
        "threads": th.get_num_threads(),
        "ms_median": {n: 1e3 * statistics.median(v) for n, v in times["wall_s"].items()},
        "ms_min": {n: 1e3 * min(v) for n, v in times["wall_s"].items()},
        "cpu_ms_median": {n: 1e3 * statistics.median(v) for n, v in times["cpu_s"].items()},
        "max_relative_deviation_from_default": deviation,
    }
    os.makedirs(os.path.dirname(args.output) or ".", exist_ok=True)
    with open(args.output, "w") as f:
        json.dump(results, f, indent=2)
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
