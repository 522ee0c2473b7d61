"""Packaged, versioned EVT-Bench-style episode suites (``{name}_{split}.json``), written by ``sim/make_suites.py``."""
