"""R2-Dreamer: Barlow-Twins redundancy reduction between latent features and image embeddings.

Paper: Morihira et al., "R2-Dreamer: Redundancy-Reduced World Models without Decoders or
Augmentation" (2025); reference code NM512/r2dreamer. Loss as docs/methods/r2dreamer.md.
"""

from __future__ import annotations

from torch import Tensor, nn

from phbench.agent import Batch, WorldModelAgent, WorldModelPass
from phbench.config_schema import number
from phbench.nets.layers import init_backbone_
from phbench.objectives import barlow_twins_loss

# None of its own: objective and values are the reference code's. The shared backbone's
# departures (phbench.deviations.BACKBONE_DEVIATIONS) apply: docs/methods/r2dreamer.md.
DEVIATIONS: tuple[str, ...] = ()
CONFIG_RULES = {"barlow_lambda": number(0.0)}  # its keys under `method.` (phbench.config_schema)


class R2Dreamer(WorldModelAgent):
    """World model trained by decorrelating projected features against detached embeddings."""

    def __init__(self, *, barlow_lambda: float, **base) -> None:
        super().__init__(**base)
        self.barlow_lambda = barlow_lambda
        self.projector = nn.Linear(self.feat_dim, self.encoder.out_dim, bias=False)  # F -> E
        init_backbone_(self.projector)

    def representation_losses(self, batch: Batch, wm: WorldModelPass) -> dict[str, Tensor]:
        projected = self.projector(wm.feat).flatten(0, 1)  # (B*T, E)
        target = wm.embed.detach().flatten(0, 1)  # detach essential: docs/methods/r2dreamer.md
        return {"barlow": barlow_twins_loss(projected, target, self.barlow_lambda)}
