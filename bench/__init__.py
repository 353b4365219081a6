"""Benchmarks (``aramis bench NAME``): each prints comparison lines, not part of the tests."""
