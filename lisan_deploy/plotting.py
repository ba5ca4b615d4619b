"""Figures: matplotlib without a display, and PNGs written atomically."""

from __future__ import annotations


def pyplot():
    """matplotlib.pyplot on the Agg backend (no display on deployment and CI machines)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path, dpi: int = 110) -> None:
    """Lay out `fig`, write it as a PNG through a temporary file, and close it."""
    from .atomic import atomic_path

    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=dpi)
    pyplot().close(fig)
