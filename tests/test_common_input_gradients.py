import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import NatureCNN
from torch.nn import functional as F

from sb3_qtopt.common.input_gradients import FoldInputGradConv2d


def input_grad(fn, x: th.Tensor, g: th.Tensor, fold: bool) -> th.Tensor:
    x = x.clone().requires_grad_(True)
    if fold:
        with FoldInputGradConv2d():
            y = fn(x)
    else:
        y = fn(x)
    (grad,) = th.autograd.grad((y * g).sum(), x)
    return grad


@pytest.mark.parametrize(
    "shape, kernel, stride, padding, bias",
    [
        ((3, 1, 65, 84), 8, 4, 0, True),  # NatureCNN's first layer on an Excavation-v0 image
        ((2, 1, 17, 11), 3, 1, 1, False),
        ((2, 1, 20, 23), (5, 3), (2, 3), (2, 0), True),  # remainder rows/columns get zero gradient
    ],
)
def test_fold_input_gradient_equals_autograd(shape, kernel, stride, padding, bias):
    th.manual_seed(0)
    conv = th.nn.Conv2d(1, 6, kernel, stride=stride, padding=padding, bias=bias)
    x = th.rand(shape)
    g = th.randn_like(conv(x))
    with FoldInputGradConv2d():
        out = conv(x.clone().requires_grad_(True))
    assert th.equal(out, conv(x))  # the forward pass is untouched
    th.testing.assert_close(input_grad(conv, x, g, fold=True), input_grad(conv, x, g, fold=False), rtol=1e-5, atol=1e-6)


def test_fold_input_gradient_through_nature_cnn():
    th.manual_seed(0)
    cnn = NatureCNN(spaces.Box(0, 255, (1, 65, 84), np.uint8), features_dim=32)
    x = th.rand(4, 1, 65, 84)
    g = th.randn(4, 32)
    fast, ref = input_grad(cnn, x, g, fold=True), input_grad(cnn, x, g, fold=False)
    assert ref.abs().max() > 0
    th.testing.assert_close(fast, ref, rtol=1e-5, atol=1e-7)


def test_only_single_channel_convolutions_with_input_gradients_are_replaced():
    th.manual_seed(0)
    single, multi = th.nn.Conv2d(1, 4, 3), th.nn.Conv2d(2, 4, 3)
    with FoldInputGradConv2d():
        # single channel, input needs a gradient: no graph to the weights (only input gradients are wanted)
        out_single = single(th.rand(2, 1, 8, 8, requires_grad=True))
        # several channels, or an input without gradient: the ordinary convolution, weights in the graph
        out_multi = multi(th.rand(2, 2, 8, 8, requires_grad=True))
        out_plain = single(th.rand(2, 1, 8, 8))
        out_functional = F.conv2d(th.rand(2, 1, 8, 8), single.weight, dilation=2)
    assert out_single.requires_grad
    with pytest.raises(RuntimeError, match="not have been used in the graph"):
        th.autograd.grad(out_single.sum(), single.weight)
    for out, conv in ((out_multi, multi), (out_plain, single), (out_functional, single)):
        (grad,) = th.autograd.grad(out.sum(), conv.weight)
        assert grad.abs().sum() > 0


def test_disabled_context_is_a_no_op():
    conv = th.nn.Conv2d(1, 4, 3)
    with FoldInputGradConv2d(enabled=False):
        out = conv(th.rand(2, 1, 8, 8, requires_grad=True))
    (grad,) = th.autograd.grad(out.sum(), conv.weight)
    assert grad.abs().sum() > 0


def test_other_devices_keep_the_ordinary_convolution():
    """Only CPU tensors take the fold path (where it was measured); "meta" stands in for CUDA here."""
    with FoldInputGradConv2d():
        cpu = th.nn.Conv2d(1, 4, 3)(th.rand(2, 1, 8, 8, requires_grad=True))
        meta = th.nn.Conv2d(1, 4, 3, device="meta")(th.rand(2, 1, 8, 8, device="meta", requires_grad=True))
    assert cpu.grad_fn is not None and "FoldInputGrad" in cpu.grad_fn.name()
    assert meta.grad_fn is not None and "FoldInputGrad" not in meta.grad_fn.name()
