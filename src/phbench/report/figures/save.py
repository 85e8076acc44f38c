"""Writing a figure to disk: PNG and PDF, atomically, with no date in the PDF so unchanged
figures keep their bytes."""

from __future__ import annotations

import io
from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from phbench.rundir import records


def save_figure(fig: Figure, out_dir: Path | str, name: str) -> list[Path]:
    """Write `fig` as ``<name>.png`` (150 dpi) and ``<name>.pdf`` atomically."""
    FigureCanvasAgg(fig)
    paths = []
    for ext, kwargs in (("png", {"dpi": 150}), ("pdf", {"metadata": {"CreationDate": None}})):
        buffer = io.BytesIO()
        fig.savefig(buffer, format=ext, bbox_inches="tight", **kwargs)
        path = Path(out_dir) / f"{name}.{ext}"
        records.atomic_write_bytes(path, buffer.getvalue())
        paths.append(path)
    return paths
