"""Benchmarks: scripts that print numbers and write docs/ (not timed tests).

    python3 -m run.bench accuracy [--quick]   error against wall time (docs/accuracy.*)
    python3 -m run.bench hard [--quick]       the hard cases (docs/hard_cases.*)
    python3 -m run.bench profile [--quick]    where the time goes (docs/performance.md)
"""
