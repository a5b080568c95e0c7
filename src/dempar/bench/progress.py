"""The benchmarks' progress meter: :class:`dempar.progress.Progress`, shown only on a
terminal."""

from __future__ import annotations

from ..progress import Progress

__all__ = ["Progress"]
