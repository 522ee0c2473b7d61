"""Benchmarks: commands that measure the real code paths and print tables of ratios. Nothing imports this room."""
