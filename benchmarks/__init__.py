"""formtrack's benchmark suite (issue 4): ``python -m benchmarks [--quick] [--json FILE]``.

The cases live in :mod:`formtrack.bench` so that ``formtrack bench`` runs the
same suite from an installed package; ``RESULTS.md`` beside this file records
a run.
"""
