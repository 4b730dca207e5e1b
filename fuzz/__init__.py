"""Fuzz targets shared by ``fuzz/run.py`` (atheris, coverage-guided) and the short hypothesis
version in the default test run (tests/test_hardening_fuzz.py)."""
