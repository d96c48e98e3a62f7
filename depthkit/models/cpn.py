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

__all__ = ["CPN", "CPNConfig", "cpn_loss"]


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
        self.joint_net = nn.Sequential(nn.Linear(c.latent_fc + c.state_fc, c.joint), nn.ReLU(),
                                       nn.Linear(c.joint, c.joint))
        self.action_net = nn.Sequential(nn.Linear(c.action, c.action_fc), nn.ReLU(),
                                        nn.Linear(c.action_fc, c.action_fc))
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
