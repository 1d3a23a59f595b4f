"""Training runs: the loop (``loop``), its sessions, checkpoints, the background evaluator and the run folder.

``runs`` (the run folder's layout, logs, pointers and lock) imports no torch, so readers of a run folder
(the grid, the lab's monitor) stay light; ``from lmag_core.training.loop import train`` starts a run.
"""
