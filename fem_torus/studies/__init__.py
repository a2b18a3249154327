"""Studies over many runs: the work-precision diagram and the stability matrix."""
