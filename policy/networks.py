"""The paper's networks (docs/algorithm.md §6): a conv encoder with a spatial soft-argmax, the shared
decentralised actor and the shared centralised critic, and the naive flatten-CNN of the ablation."""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Any

import torch
from cfswarm.policy.baselines import GOAL_FEATURES
from torch import nn

CONV_LAYERS = ((32, 4, 2), (64, 3, 2), (64, 2, 1))  # (filters, kernel, stride), no padding
HIDDEN = 128
FEATURES = 128  # 64 channels x (x, y) keypoints


@dataclass(frozen=True)
class NetworkConfig:
    image_size: int = 32
    in_channels: int = 3
    encoder: str = "softargmax"  # or "flatten": the naive CNN of the paper's Fig. 6
    conv3_relu: bool = False  # a ReLU would zero negative responses (docs/algorithm.md §10 #21)
    goal_input: bool = False  # the actor also reads its base controller's plan (GoalPlan.features, docs/policy.md §5.3)

    @property
    def state_dim(self) -> int:
        """The per-agent vector the fully connected layers read beside the image features: velocity (and plan)."""
        return 2 + (GOAL_FEATURES if self.goal_input else 0)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def conv_output_size(image_size: int) -> int:
    size = image_size
    for _, kernel, stride in CONV_LAYERS:
        size = (size - kernel) // stride + 1
    return size


class _Bfloat16ReLU(torch.autograd.Function):
    """In-place ReLU of a bfloat16 tensor through its int16 bit pattern: a negative number (and -0.0) has
    the sign bit set, so clamping the int16 view at 0 zeroes exactly what ReLU zeroes. torch's bfloat16
    ReLU on CPU ran ~4x slower than this vectorised integer clamp (docs/policy.md §4); backward is torch's."""

    @staticmethod
    def forward(ctx: Any, features: torch.Tensor) -> torch.Tensor:
        features.view(torch.int16).clamp_min_(0)
        ctx.mark_dirty(features)
        ctx.save_for_backward(features)
        return features

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> torch.Tensor:
        (output,) = ctx.saved_tensors
        result: torch.Tensor = torch.ops.aten.threshold_backward(grad, output, 0)
        return result


class ReLU(nn.ReLU):
    """nn.ReLU in place, by the integer clamp for bfloat16 tensors on the CPU (training under autocast)."""

    def __init__(self) -> None:
        super().__init__(inplace=True)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        if features.dtype == torch.bfloat16 and features.device.type == "cpu":
            result: torch.Tensor = _Bfloat16ReLU.apply(features)  # type: ignore[no-untyped-call]  # torch leaves apply unannotated
            return result
        return super().forward(features)


class SpatialSoftArgmax(nn.Module):
    """Per channel: softmax over the h*w positions (temperature exp(log_t), learnable), then the
    expected (x, y) on a linspace(-1, 1) grid. (B, C, h, w) -> (B, 2C), ordered x0, y0, x1, y1, ..."""

    grid: torch.Tensor  # (h*w, 2), a registered buffer

    def __init__(self, height: int, width: int):
        super().__init__()
        ys, xs = torch.meshgrid(torch.linspace(-1, 1, height), torch.linspace(-1, 1, width), indexing="ij")
        self.register_buffer("grid", torch.stack([xs.reshape(-1), ys.reshape(-1)], dim=1))  # (h*w, 2)
        self.log_temperature = nn.Parameter(torch.zeros(()))

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        b, c, h, w = features.shape
        weights = torch.softmax(features.reshape(b, c, h * w) / self.log_temperature.exp(), dim=-1)
        return (weights @ self.grid).reshape(b, 2 * c)


class Encoder(nn.Module):
    """Image (B, C, H, W) -> 128 features."""

    def __init__(self, config: NetworkConfig):
        super().__init__()
        layers: list[nn.Module] = []
        channels = config.in_channels
        for index, (filters, kernel, stride) in enumerate(CONV_LAYERS):
            layers.append(nn.Conv2d(channels, filters, kernel, stride))
            if index < len(CONV_LAYERS) - 1 or config.conv3_relu or config.encoder == "flatten":
                layers.append(ReLU())  # in place: 25 % of an update's time saved
            channels = filters
        self.conv = nn.Sequential(*layers)
        size = conv_output_size(config.image_size)
        if size < 1:
            raise ValueError(f"image_size {config.image_size} is too small for the three conv layers")
        if config.encoder == "softargmax":
            self.head: nn.Module = SpatialSoftArgmax(size, size)
        elif config.encoder == "flatten":
            self.head = nn.Sequential(nn.Flatten(), nn.Linear(channels * size * size, FEATURES), ReLU())
        else:
            raise ValueError(f"encoder {config.encoder!r} is neither 'softargmax' nor 'flatten'")

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        result: torch.Tensor = self.head(self.conv(image))
        return result


def _mlp(inputs: int, outputs: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Linear(inputs, HIDDEN),
        nn.ReLU(inplace=True),
        nn.Linear(HIDDEN, HIDDEN),
        nn.ReLU(inplace=True),
        nn.Linear(HIDDEN, outputs),
    )


class Actor(nn.Module):
    """Shared decentralised actor: (image (B, 3, H, W), own velocity (B, 2)[, plan (B, GOAL_FEATURES)]) -> action
    (B, 2) in [-1, 1]. The plan input exists only with `goal_input` (a residual actor that sees its base's goal)."""

    def __init__(self, config: NetworkConfig = NetworkConfig()):
        super().__init__()
        self.config = config
        self.encoder = Encoder(config)
        self.mlp = _mlp(FEATURES + config.state_dim, 2)
        last = self.mlp[-1]
        assert isinstance(last, nn.Linear)  # _mlp ends with the output layer
        nn.init.uniform_(last.weight, -3e-3, 3e-3)  # as maddpg-pytorch: start near a = 0
        nn.init.uniform_(last.bias, -3e-3, 3e-3)

    def preactivation(
        self, image: torch.Tensor, velocity: torch.Tensor, goal: torch.Tensor | None = None
    ) -> torch.Tensor:
        """The output before tanh (the trainer regularises its square, docs/algorithm.md §7)."""
        if (goal is not None) != self.config.goal_input:
            raise ValueError(f"this actor {'needs' if self.config.goal_input else 'takes no'} a goal input")
        state = [velocity] if goal is None else [velocity, goal]
        result: torch.Tensor = self.mlp(torch.cat([self.encoder(image), *state], dim=-1))
        return result

    def forward(self, image: torch.Tensor, velocity: torch.Tensor, goal: torch.Tensor | None = None) -> torch.Tensor:
        return torch.tanh(self.preactivation(image, velocity, goal))


class Critic(nn.Module):
    """Shared centralised critic: the N images stacked on channels (B, 3N, H, W), all agents' state vectors
    (B, state_dim * N: velocities, and plans with `goal_input`) and all actions (B, 2N) -> Q (B, 1). `encode` once,
    `head` per action (docs/algorithm.md §7)."""

    def __init__(self, n_agents: int, config: NetworkConfig = NetworkConfig()):
        super().__init__()
        self.n_agents = n_agents
        self.config = replace(config, in_channels=config.in_channels * n_agents)
        self.encoder = Encoder(self.config)
        self.mlp = _mlp(FEATURES + (config.state_dim + 2) * n_agents, 1)

    def encode(self, images: torch.Tensor) -> torch.Tensor:
        result: torch.Tensor = self.encoder(images)
        return result

    def head(self, features: torch.Tensor, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        result: torch.Tensor = self.mlp(torch.cat([features, states, actions], dim=-1))
        return result

    def forward(self, images: torch.Tensor, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        return self.head(self.encode(images), states, actions)
