"""PilotNet (NVIDIA DAVE-2), the paper's main single-frame baseline.

Layers as published: 66x200 YUV input with fixed scaling, five valid convolutions (24@5x5 s2,
36@5x5 s2, 48@5x5 s2, 64@3x3, 64@3x3), flatten (1152), FC 100 -> 50 -> 10 -> 1. The only addition
is dropout before the FC stack, because this project trains it on a few thousand frames. It sees
one frame, no state, and predicts the standardised angle only.

``height=88`` is the Deep Steering paper's PilotNet baseline: the same layers on 200x88, whose
last map is 4x18 (flatten 4,608), 0.59M parameters as in the paper's table; at 66 the last map
is 1x18 and the network has 0.25M.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any

from torch import Tensor, nn

from ..errors import ModelError
from .preprocess import Preprocess

__all__ = ["PilotNetConfig", "PilotNet"]

_CONVS = ((24, 5, 2), (36, 5, 2), (48, 5, 2), (64, 3, 1), (64, 3, 1))
_FCS = (100, 50, 10)


@dataclass(frozen=True)
class PilotNetConfig:
    """PilotNet's 200x66 YUV input (or the Deep Steering paper's 200x88) after ``crop_top``
    of the source; dropout rate."""

    width: int = 200
    height: int = 66
    crop_top: float = 0.35
    crop_bottom: float = 0.0
    dropout: float = 0.5

    def __post_init__(self) -> None:
        if (self.width, self.height) not in ((200, 66), (200, 88)):
            raise ModelError("pilotnet config: the input is 200x66 (NVIDIA's) or 200x88 (the "
                             "Deep Steering paper's baseline)")
        if not 0.0 <= self.dropout < 1.0:
            raise ModelError("pilotnet config: dropout must be in [0, 1)")
        # written so that NaN fails too (every comparison with NaN is false)
        if not (self.crop_top >= 0.0 and self.crop_bottom >= 0.0
                and self.crop_top + self.crop_bottom < 0.95):
            raise ModelError("pilotnet config: crop_top + crop_bottom must be in [0, 0.95)")

    @property
    def receptive_frames(self) -> int:
        return 1

    def preprocess(self) -> Preprocess:
        return Preprocess(self.width, self.height, self.crop_top, self.crop_bottom, "yuv")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PilotNetConfig:
        unknown = sorted(set(data) - {f.name for f in fields(cls)}) if isinstance(data, dict) \
            else ["<not a table>"]
        if unknown:
            raise ModelError(f"pilotnet config: unknown keys {unknown}")
        try:
            return cls(**data)
        except (TypeError, ValueError) as exc:
            raise ModelError(f"pilotnet config: {exc}") from exc


class PilotNet(nn.Module):
    """``[B, 3, H, 200]`` YUV in [-1, 1] (H = 66 or 88) -> ``[B, 1]`` standardised angle."""

    kind = "pilotnet"

    def __init__(self, config: PilotNetConfig | None = None) -> None:
        super().__init__()
        self.config = config or PilotNetConfig()
        layers: list[nn.Module] = []
        in_ch = 3
        for out_ch, k, s in _CONVS:
            layers += [nn.Conv2d(in_ch, out_ch, k, stride=s), nn.ReLU()]
            in_ch = out_ch
        self.convs = nn.Sequential(*layers)
        fc: list[nn.Module] = [nn.Flatten(), nn.Dropout(self.config.dropout)]
        h, w = self.config.height, self.config.width
        for _, k, st in _CONVS:  # valid convolutions
            h, w = (h - k) // st + 1, (w - k) // st + 1
        width = _CONVS[-1][0] * h * w
        for n in _FCS:
            fc += [nn.Linear(width, n), nn.ReLU()]
            width = n
        fc.append(nn.Linear(width, 1))
        self.fc = nn.Sequential(*fc)

    def conv_outputs(self, x: Tensor) -> list[Tensor]:
        """Post-ReLU maps of the five convolutions (VisualBackProp uses them)."""
        outs = []
        for layer in self.convs:
            x = layer(x)
            if isinstance(layer, nn.ReLU):
                outs.append(x)
        return outs

    def forward(self, x: Tensor) -> Tensor:
        return self.fc(self.convs(x))
