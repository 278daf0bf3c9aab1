"""Generated data shared by the tests and the benchmarks (no downloads): hands, object crops, small banks,
analytic pointing scenes. :mod:`membank.testing` holds the bank-side rows.

- :mod:`pipeline.testing.runtime_data`: random and pinch hands, object crops, simulated views, small banks.
- :mod:`pipeline.testing.pointing_scenes`: a plane and boxes ray-cast into exact depth, and a pointing hand.
"""
