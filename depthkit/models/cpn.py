"""The Collision Prediction Network, as in the authors' seVAE-CPN.

latent μ (128) -> dense 128 (linear); state s (6) -> dense 32 + ReLU -> dense 32;
concatenated -> dense 128 + ReLU -> dense 128, split into the LSTM's initial (h, c) of 64
units each; every action step (4) -> dense 16 + ReLU -> dense 16 -> the LSTM; per step dense
32 + ReLU -> dense 1: the logit of the collision probability ĉ_{t+1..t+T}.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import torch
from torch import nn

__all__ = ["CPN", "CPNConfig", "EndToEndCPN", "ResNet8", "cpn_loss"]


@dataclass(frozen=True)
class CPNConfig:
    latent: int = 128
    state: int = 6
    action: int = 4
    latent_fc: int = 128
    state_fc: int = 32
    joint: int = 128
    action_fc: int = 16
    lstm: int = 64
    out_fc: int = 32

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class CPN(nn.Module):
    def __init__(self, config: CPNConfig | None = None) -> None:
        super().__init__()
        c = self.config = config or CPNConfig()
        if c.joint != 2 * c.lstm:
            raise ValueError(f"joint width {c.joint} must be twice the LSTM width {c.lstm} (it splits into h, c)")
        self.latent_net = nn.Linear(c.latent, c.latent_fc)
        self.state_net = nn.Sequential(nn.Linear(c.state, c.state_fc), nn.ReLU(), nn.Linear(c.state_fc, c.state_fc))
        self.joint_net = nn.Sequential(
            nn.Linear(c.latent_fc + c.state_fc, c.joint), nn.ReLU(), nn.Linear(c.joint, c.joint)
        )
        self.action_net = nn.Sequential(
            nn.Linear(c.action, c.action_fc), nn.ReLU(), nn.Linear(c.action_fc, c.action_fc)
        )
        self.lstm = nn.LSTM(c.action_fc, c.lstm, batch_first=True)
        self.head = nn.Sequential(nn.Linear(c.lstm, c.out_fc), nn.ReLU(), nn.Linear(c.out_fc, 1))

    def initial_state(self, latent: torch.Tensor, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(h0, c0), each (B, lstm), from the latent (B, 128) and partial state (B, 6)."""
        joint = self.joint_net(torch.cat([self.latent_net(latent), self.state_net(state)], dim=-1))
        h0, c0 = joint.chunk(2, dim=-1)
        return h0.contiguous(), c0.contiguous()

    def rollout(self, h0: torch.Tensor, c0: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Logits (B, T) for action sequences (B, T, 4) from initial LSTM states (B, lstm)."""
        out, _ = self.lstm(self.action_net(actions), (h0[None], c0[None]))
        return self.head(out).squeeze(-1)

    def forward(self, latent: torch.Tensor, state: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        h0, c0 = self.initial_state(latent, state)
        return self.rollout(h0, c0, actions)


def cpn_loss(logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Binary cross-entropy per horizon step, averaged over steps and batch."""
    return nn.functional.binary_cross_entropy_with_logits(logits, labels.float())


class ResNet8(nn.Module):
    """The ORACLE image branch: DroNet's ResNet-8, with batch norm and max-pool, on raw depth."""

    def __init__(self, in_channels: int = 1) -> None:
        super().__init__()
        self.stem = nn.Sequential(nn.Conv2d(in_channels, 32, 5, stride=2, padding=2), nn.MaxPool2d(3, stride=2))
        self.blocks = nn.ModuleList([_ResBlock(32, 32), _ResBlock(32, 64), _ResBlock(64, 128)])
        self.out = nn.ReLU()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.stem(x)
        for block in self.blocks:
            x = block(x)
        return torch.flatten(self.out(x), 1)


class _ResBlock(nn.Module):
    def __init__(self, cin: int, cout: int) -> None:
        super().__init__()
        self.main = nn.Sequential(
            nn.BatchNorm2d(cin),
            nn.ReLU(),
            nn.Conv2d(cin, cout, 3, stride=2, padding=1),
            nn.BatchNorm2d(cout),
            nn.ReLU(),
            nn.Conv2d(cout, cout, 3, stride=1, padding=1),
        )
        self.skip = nn.Conv2d(cin, cout, 1, stride=2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.main(x) + self.skip(x)


class EndToEndCPN(nn.Module):
    """The end-to-end baseline: ResNet-8 features of the depth image replace the seVAE latent.

    ``image_features`` maps (B, 1, H, W) to the same 128 values the CPN takes as its latent;
    everything after is the CPN unchanged, so the planner and the evaluation treat both alike.
    """

    def __init__(self, height: int, width: int, config: CPNConfig | None = None) -> None:
        super().__init__()
        self.size = (height, width)
        self.backbone = ResNet8()
        with torch.no_grad():
            n = self.backbone(torch.zeros(1, 1, height, width)).shape[1]
        self.cpn = CPN(config)
        self.project = nn.Linear(n, self.cpn.config.latent)
        self.config = self.cpn.config

    def image_features(self, image: torch.Tensor) -> torch.Tensor:
        return self.project(self.backbone(image))

    def initial_state(self, latent: torch.Tensor, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.cpn.initial_state(latent, state)

    def rollout(self, h0: torch.Tensor, c0: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        return self.cpn.rollout(h0, c0, actions)

    def forward(self, image: torch.Tensor, state: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        return self.cpn(self.image_features(image), state, actions)
