"""Building blocks of Deep Steering: the ST-Conv block and the ConvLSTM cell.

Both are written so that the full-clip forward pass and the one-frame streaming step run the very
same operations: an ST-Conv block applied to exactly ``temporal_kernel`` input slices yields one
output slice, and the ConvLSTM cell is stepped one time slice at a time in both paths.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

__all__ = ["STConv", "ConvLSTMCell"]


class STConv(nn.Module):
    """3-D convolution over (time, height, width), valid padding, then ReLU and dropout.

    Input and output are ``[batch, channels, time, height, width]``; time shrinks by
    ``temporal_kernel - 1`` (no temporal padding, as in the paper: 15 frames -> 13 after the
    first layer), space by the kernel and stride.
    """

    def __init__(self, in_channels: int, out_channels: int, temporal_kernel: int,
                 spatial_kernel: int, stride: int, dropout: float) -> None:
        super().__init__()
        self.temporal_kernel = temporal_kernel
        self.spatial_kernel = spatial_kernel
        self.stride = stride
        self.conv = nn.Conv3d(in_channels, out_channels,
                              (temporal_kernel, spatial_kernel, spatial_kernel),
                              stride=(1, stride, stride))
        self.dropout = nn.Dropout(dropout)

    def forward(self, x: Tensor) -> Tensor:
        return self.dropout(torch.relu(self.conv(x)))


class ConvLSTMCell(nn.Module):
    """ConvLSTM (Shi et al. 2015) with peepholes; torch has no convolutional LSTM, hence by hand.

    Every input-to-state and state-to-state product is a convolution ("same" padding, so the
    hidden state keeps the input's spatial size; the paper uses a valid convolution and zero-pads
    H back to X's size, which keeps the same structure). The two convolutions ``Wx*X + Wh*H`` are
    one convolution over the channel concatenation ``[X, H]``. Peepholes ``Wc o C`` are
    elementwise weights over (channel, y, x), so the cell is tied to one spatial size.
    H_t = o_t * tanh(C_t) (the standard form; the paper's tanh(C_{t-1}) is a typo).
    """

    def __init__(self, in_channels: int, hidden: int, kernel: int, size: tuple[int, int]) -> None:
        super().__init__()
        self.hidden = hidden
        self.size = size
        self.gates = nn.Conv2d(in_channels + hidden, 4 * hidden, kernel, padding=kernel // 2)
        self.peep_i = nn.Parameter(torch.zeros(hidden, *size))
        self.peep_f = nn.Parameter(torch.zeros(hidden, *size))
        self.peep_o = nn.Parameter(torch.zeros(hidden, *size))
        with torch.no_grad():  # forget gate starts open, so the state is kept early in training
            self.gates.bias[hidden:2 * hidden].fill_(1.0)

    def initial_state(self, batch: int, like: Tensor) -> tuple[Tensor, Tensor]:
        zeros = like.new_zeros(batch, self.hidden, *self.size)
        return zeros, zeros.clone()

    def forward(self, x: Tensor, state: tuple[Tensor, Tensor]) -> tuple[Tensor, Tensor]:
        """One time step: ``x`` [B, C, h, w], ``state`` (H, C) -> (H', C')."""
        h, c = state
        gi, gf, gg, go = torch.chunk(self.gates(torch.cat([x, h], dim=1)), 4, dim=1)
        i = torch.sigmoid(gi + self.peep_i * c)
        f = torch.sigmoid(gf + self.peep_f * c)
        c_new = f * c + i * torch.tanh(gg)
        o = torch.sigmoid(go + self.peep_o * c_new)
        return o * torch.tanh(c_new), c_new
