"""``python -m probemde_core.arm [--check]``: (re)write urdf/virtuoso_arm.urdf from config/arm.yaml."""
from .urdf import main

raise SystemExit(main())
