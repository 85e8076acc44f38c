"""What a training run prints: its own lines, not the libraries' notices.

Each filter names the message and the module that emits it, so any other warning or log record
of the same libraries still shows.
"""

from __future__ import annotations

import logging
import warnings

# Lightning's start-up notices (logger "lightning.pytorch.utilities.rank_zero", INFO): an
# advertisement for its cloud logger and the accelerator inventory, which manifest.json records.
LIGHTNING_NOTICES = ("💡 Tip: ", "GPU available: ", "TPU available: ", "HPU available: ")


class _DropNotices(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.msg).startswith(LIGHTNING_NOTICES)


_NOTICE_FILTER = _DropNotices()


def quiet_third_party_output() -> None:
    """Install the filters (idempotent)."""
    for name in ("lightning.pytorch.utilities.rank_zero", "lightning.fabric.utilities.rank_zero"):
        logger = logging.getLogger(name)
        if _NOTICE_FILTER not in logger.filters:
            logger.addFilter(_NOTICE_FILTER)
    # Lightning's pytree helper builds torch's deprecated LeafSpec on every optimizer step
    # (a FutureWarning of torch, raised from that Lightning module).
    warnings.filterwarnings(
        "ignore",
        message=r"`isinstance\(treespec, LeafSpec\)` is deprecated",
        category=FutureWarning,
        module=r"lightning\.pytorch\.utilities\._pytree",
    )
    # dm_control's imports log at INFO which GL backend they load; Hydra's job logging would
    # print those records in a multirun.
    for name in ("absl", "OpenGL.acceleratesupport"):
        logging.getLogger(name).setLevel(logging.WARNING)
