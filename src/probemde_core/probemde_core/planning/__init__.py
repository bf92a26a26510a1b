"""Probe planners: the shared base, the paper's planner and baselines, look-ahead, the exhaustive grid, SVGD."""
