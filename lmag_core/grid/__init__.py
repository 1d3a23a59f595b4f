"""Experiment grids: a TOML grid as typed cells (``spec``), one cell's run (``cell``) and the grid on Ray
(``runner``, behind ``lmag experiment``)."""

from lmag_core.grid.spec import Cell, Grid, load_grid

__all__ = ["Cell", "Grid", "load_grid"]
