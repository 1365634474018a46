"""Faster gradients with respect to single-channel image inputs, for CAT's perturbation gradients.

CAT needs ``grad_s Q_i(s + d, a)`` through the image network twice per gradient step (eq. 19, one per
critic). For a depth image (one input channel), the last step of that backward pass, the input gradient
of the first convolution, is the slowest op of the whole CAT step on CPU: oneDNN's backward-data kernel
for ``in_channels=1`` ran at about 34 ms per batch of 256 1x65x84 images (NatureCNN's 8x8 / stride 4
layer), where the same result as one matrix product plus ``F.fold`` (col2im) takes about 10 ms.
Neither torch nor SB3 offers a switch for this one layer (``torch.backends.mkldnn.flags`` is global and
makes the other layers' backward 2-4x slower), hence :class:`FoldInputGradConv2d`: inside it, the
``conv2d`` calls that take a single-channel CPU input compute their input gradient that way. The forward
pass is unchanged; the gradient is the same sum in another order (equal to rounding, tested).
"""

from collections.abc import Sequence
from typing import Any

import torch as th
from torch.nn import functional as F
from torch.overrides import TorchFunctionMode


def _pair(value: int | Sequence[int]) -> tuple[int, int]:
    if isinstance(value, int):
        return value, value
    first, second = value
    return int(first), int(second)


class _Conv2dFoldInputGrad(th.autograd.Function):
    """``conv2d`` whose backward returns the input gradient only, as one matmul + ``F.fold``."""

    @staticmethod
    def forward(x: th.Tensor, weight: th.Tensor, bias: th.Tensor | None, stride: tuple[int, int], padding: tuple[int, int]):
        return F.conv2d(x, weight, bias, stride, padding)

    @staticmethod
    def setup_context(ctx: Any, inputs: tuple[Any, ...], output: th.Tensor) -> None:
        x, weight, _, stride, padding = inputs
        ctx.save_for_backward(weight)
        ctx.input_size = tuple(x.shape[-2:])
        ctx.stride, ctx.padding = stride, padding

    @staticmethod
    def backward(ctx: Any, grad_output: th.Tensor):
        (weight,) = ctx.saved_tensors
        n, c_out = grad_output.shape[:2]
        # (c_in*kh*kw, c_out) @ (n, c_out, positions) -> columns (n, c_in*kh*kw, positions), then col2im
        columns = th.matmul(weight.reshape(c_out, -1).t(), grad_output.reshape(n, c_out, -1))
        grad_x = F.fold(columns, ctx.input_size, tuple(weight.shape[-2:]), stride=ctx.stride, padding=ctx.padding)
        return grad_x, None, None, None, None


class FoldInputGradConv2d(TorchFunctionMode):
    """
    Context manager: ``conv2d`` calls on a single-channel input compute their *input* gradient as
    matmul + ``F.fold`` (see the module docstring).

    Only for graphs that are differentiated with respect to their inputs: such convolutions record no
    gradient for their weight and bias (CAT's ``autograd.grad`` asks for the perturbation's gradient only).
    Convolutions on other devices than the CPU, with several input channels, groups, dilation or string
    padding are left alone.

    :param enabled: ``False`` makes the context a no-op (for comparisons)
    """

    def __init__(self, enabled: bool = True):
        super().__init__()
        self.enabled = enabled

    def __torch_function__(self, func: Any, types: Any, args: Sequence[Any] = (), kwargs: dict[str, Any] | None = None) -> Any:
        kwargs = kwargs or {}
        if self.enabled and (func is th.conv2d or func is F.conv2d):
            call = self._fold_call(*args, **kwargs)
            if call is not None:
                return call
        return func(*args, **kwargs)

    @staticmethod
    def _fold_call(
        x: th.Tensor,
        weight: th.Tensor,
        bias: th.Tensor | None = None,
        stride: int | Sequence[int] = 1,
        padding: int | Sequence[int] | str = 0,
        dilation: int | Sequence[int] = 1,
        groups: int = 1,
    ) -> th.Tensor | None:
        # CPU only: that is where oneDNN's kernel is slow and the gain was measured (cuDNN is not known to be)
        if (
            x.device.type != "cpu"
            or x.dim() != 4
            or weight.shape[1] != 1
            or groups != 1
            or isinstance(padding, str)
            or _pair(dilation) != (1, 1)
            or not x.requires_grad
        ):
            return None
        detached_bias = None if bias is None else bias.detach()
        return _Conv2dFoldInputGrad.apply(x, weight.detach(), detached_bias, _pair(stride), _pair(padding))
