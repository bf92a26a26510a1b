"""ProbeMDE functional core: everything that computes, with no ROS import.

Scenes and rendering, the camera model, sparse sampling, the U-Net ensemble and its
uncertainty gradient, SVGD and the probe planners, the concentric-tube arm model,
metrics, the benchmark and bag I/O. Nodes in ``probemde_nodes`` only convert messages
and call into this package.
"""

__version__ = "0.1.0"
