"""Benchmarks that print figures and the command reproducing them (`python -m probemde_core.bench.<name>`)."""
