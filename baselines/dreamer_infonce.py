"""Dreamer-InfoNCE: a contrastive loss between latent features and image embeddings.

The contrastive baseline as reproduced in the R2-Dreamer code base (Morihira et al.,
"R2-Dreamer: Redundancy-Reduced World Models without Decoders or Augmentation", 2025;
reference code NM512/r2dreamer, `rep_loss: infonce`), i.e. the InfoNCE objective of
van den Oord et al., "Representation Learning with Contrastive Predictive Coding" (2018), Eq. 4,
between the projected posterior feature of a step and the detached embedding of the same step.
Values (docs/methods/dreamer_infonce.md): logits are raw dot products (no L2 normalisation, no
temperature), negatives are all other B*T steps of the batch, scale 1.0.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from phbench.agent import Batch, WorldModelAgent, WorldModelPass
from phbench.nets.layers import init_backbone_

DEVIATIONS: tuple[str, ...] = (
    "the R2-Dreamer reproduction's InfoNCE: raw dot-product logits (no normalisation, no "
    "temperature), all other B*T steps of the batch as negatives: "
    "docs/methods/dreamer_infonce.md, Deviations",
)


def infonce_loss(query: Tensor, key: Tensor) -> Tensor:
    """Mean cross-entropy of each query against all keys, its own key being the positive.

    Logits are the raw dot products `query @ key.T`; each row is shifted by its maximum, which
    changes nothing but the floating-point range. Computed in fp32.
    Shapes: query (N, E), key (N, E) -> scalar.
    """
    logits = query.float() @ key.float().T  # (N, N)
    logits = logits - logits.max(1, keepdim=True).values.detach()
    labels = torch.arange(len(logits), device=logits.device)  # positives on the diagonal
    return F.cross_entropy(logits, labels)


class DreamerInfoNCE(WorldModelAgent):
    """World model trained with InfoNCE between projected features and detached embeddings."""

    def __init__(self, **base) -> None:
        super().__init__(**base)
        # Same projector as R2-Dreamer: Linear F -> E, no bias (docs/methods/dreamer_infonce.md).
        self.projector = nn.Linear(self.feat_dim, self.encoder.out_dim, bias=False)
        init_backbone_(self.projector)

    def representation_losses(self, batch: Batch, wm: WorldModelPass) -> dict[str, Tensor]:
        query = self.projector(wm.feat).flatten(0, 1)  # (B*T, E)
        # (B*T, E); the detach is essential: the embedding is the target, not a second trainee
        key = wm.embed.detach().flatten(0, 1)
        return {"infonce": infonce_loss(query, key)}
