"""``python -m probemde_core.arm [--check]``: (re)write every arm's URDF (urdf/virtuoso_arm.urdf,
urdf/virtuoso_arm_left.urdf) from its config (config/arm.yaml, config/arm_left.yaml)."""
from .urdf import main

raise SystemExit(main())
