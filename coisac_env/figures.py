"""Writing figure files, shared by every package that draws (``eval.plots``, ``train.curves``),
so neither imports the other. matplotlib is imported by the caller (with the Agg backend)."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

__all__ = ["save_figure"]


def save_figure(fig: Any, path: str | Path, dpi: int = 120) -> Path:
    """Save and close a matplotlib figure through :func:`coisac_env.plan.write_bytes_atomic`
    (regular files only, atomic, the existing file's mode kept); the format follows the suffix.

    Args:
        fig: a ``matplotlib.figure.Figure``; closed afterwards, also when saving fails.
        path: the output file; its parent directories are created.
        dpi: raster resolution, dots per inch.
    """
    import matplotlib.pyplot as plt

    from coisac_env.plan import write_bytes_atomic

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    try:
        fig.savefig(buf, dpi=dpi, format=path.suffix.lstrip(".") or "png")
    finally:
        plt.close(fig)
    write_bytes_atomic(path, buf.getvalue())
    return path
