"""dempar's test suite: one subfolder per feature, reference data in ``tests/data``."""
