"""`python -m probemde_nodes.cli` == `probemde`."""
import sys

from . import main

sys.exit(main())
