"""Measuring a run: the benchmark, the exhaustive protocol, statistics, uncertainty quality, reports and figures."""
