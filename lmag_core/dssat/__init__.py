"""DSSAT-CSM behind plain Python: sites, FileX, input checks, trimmed inputs, runs (batch server), outputs."""
