"""Maintained tools outside the installed packages: the ones that make a shipped artefact or run and report a
pre-registered block, and the benchmarks behind the figures docs/RESULTS.md quotes. Each prints its figures and the
command that reproduces them; run from the repository root: `python -m bench.<name>`. Studies that answered their
question left main (docs/BENCHMARKS.md, "Studies that left main")."""
