"""Research benchmarks, outside the installed packages: each prints its figures and the command that
reproduces them. Run from the repository root: `python -m bench.<name>` (docs/BENCHMARKS.md)."""
