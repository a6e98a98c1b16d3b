"""PointNet encoder: point cloud -> latent. Trained with the VAE objective and shipped beside
the generator, so projection can start from the encoder's guess instead of random latents."""

from __future__ import annotations

import torch
from torch import nn


class PointEncoder(nn.Module):
    """(B, N, 3) points -> (mean, log-variance), each (B, C). N may differ from the generator's."""

    def __init__(self, latent_dim: int, width: int = 256):
        super().__init__()
        self.latent_dim, self.width = int(latent_dim), int(width)
        self.point_mlp = nn.Sequential(
            nn.Conv1d(3, 64, 1), nn.LeakyReLU(0.2), nn.Conv1d(64, 128, 1), nn.LeakyReLU(0.2),
            nn.Conv1d(128, width, 1),
        )
        self.fc = nn.Sequential(nn.Linear(width, width), nn.LeakyReLU(0.2), nn.Linear(width, 2 * latent_dim))

    def forward(self, pts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        f = self.point_mlp(pts.transpose(1, 2)).max(dim=2).values
        mu, logvar = self.fc(f).chunk(2, dim=1)
        return mu, logvar.clamp(-10.0, 4.0)

    def config_dict(self) -> dict:
        return {"latent_dim": self.latent_dim, "width": self.width}
