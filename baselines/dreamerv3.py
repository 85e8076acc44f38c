"""DreamerV3: pixel reconstruction through a conv decoder (the R2-Dreamer reproduction).

Paper: Hafner et al., "Mastering Diverse Domains through World Models" (2023); decoder and
loss as reproduced in the R2-Dreamer code base, docs/methods/dreamerv3.md.
"""

from __future__ import annotations

import torch.nn.functional as F
from torch import Tensor, nn

from phbench.agent import Batch, WorldModelAgent, WorldModelPass
from phbench.nets.layers import BlockLinear, ChannelRMSNorm, RMSNorm, init_backbone_

DEVIATIONS: tuple[str, ...] = (
    "the DreamerV3 agent as reproduced in the R2-Dreamer code base (straight-through Gumbel "
    "latents, KL from raw logits, two-hot bins interpolated in raw space, R2's decoder), not the "
    "official JAX agent: docs/methods/dreamerv3.md, Deviations",
)


class ConvDecoder(nn.Module):
    """(z, h) -> image in [0, 1].

    Shapes: stoch (N, S*K), deter (N, D) -> image (N, C, H, W).
    Both parts map to a (min_res x min_res x top) map, summed, then upsampled x2 per stage.
    """

    def __init__(
        self,
        stoch_dim: int,
        deter_dim: int,
        units: int,
        obs_shape: tuple[int, int, int],
        depth: int,
        mults: list[int],
        kernel: int,
        blocks: int,
    ) -> None:
        super().__init__()
        channels, height, _ = obs_shape
        self.min_res = height // 2 ** len(mults)
        self.top = depth * mults[-1]
        flat = self.top * self.min_res**2
        self.from_deter = BlockLinear(deter_dim, flat, blocks)
        self.from_stoch = nn.Sequential(
            nn.Linear(stoch_dim, 2 * units),
            RMSNorm(2 * units),
            nn.SiLU(),
            nn.Linear(2 * units, flat),
        )
        self.merge = nn.Sequential(RMSNorm(self.top), nn.SiLU())
        layers: list[nn.Module] = []
        widths = [depth * m for m in reversed(mults)]  # e.g. 64, 64, 48, 32
        for cin, cout in zip(widths[:-1], widths[1:], strict=True):
            layers += [
                nn.Upsample(scale_factor=2, mode="nearest"),
                nn.Conv2d(cin, cout, kernel, padding=kernel // 2),
                ChannelRMSNorm(cout),
                nn.SiLU(),
            ]
        layers += [
            nn.Upsample(scale_factor=2, mode="nearest"),
            nn.Conv2d(widths[-1], channels, kernel, padding=kernel // 2),
        ]
        self.net = nn.Sequential(*layers)
        init_backbone_(self)
        self.blocks = blocks

    def forward(self, stoch: Tensor, deter: Tensor) -> Tensor:
        N, r, c = deter.shape[0], self.min_res, self.top
        # Block g of the deter map supplies channels g*c/G..(g+1)*c/G at every position.
        from_deter = self.from_deter(deter).reshape(N, self.blocks, r, r, c // self.blocks)
        from_deter = from_deter.permute(0, 2, 3, 1, 4).reshape(N, r, r, c)
        from_stoch = self.from_stoch(stoch).reshape(N, r, r, c)
        x = self.merge(from_deter + from_stoch).permute(0, 3, 1, 2)  # (N, c, r, r)
        return self.net(x).sigmoid()


class DreamerV3(WorldModelAgent):
    """World model trained by reconstructing the image from the posterior state."""

    def __init__(self, **base) -> None:
        super().__init__(**base)
        model = self.model_cfg
        rssm = model.rssm
        self.decoder = ConvDecoder(
            rssm.stoch * rssm.classes,
            rssm.deter,
            model.units,
            self.obs_shape,
            model.encoder.depth,
            list(model.encoder.mults),
            model.encoder.kernel,
            rssm.blocks,
        )

    def representation_losses(self, batch: Batch, wm: WorldModelPass) -> dict[str, Tensor]:
        B, T = batch.shape
        decoded = self.decoder(wm.post.stoch.flatten(0, 1).flatten(-2), wm.post.deter.flatten(0, 1))
        target = batch.image.flatten(0, 1).float() / 255.0  # (B*T, C, H, W) in [0, 1]
        squared = F.mse_loss(decoded.float(), target, reduction="none")
        return {"image": squared.sum((1, 2, 3)).mean()}  # sum over pixels, mean over (b, t)
