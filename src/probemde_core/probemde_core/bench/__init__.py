"""Micro-benchmarks of the core (run as ``python -m probemde_core.bench.<name>``)."""
