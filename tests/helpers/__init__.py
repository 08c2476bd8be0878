"""Shared test helpers (importable as ``helpers.*`` from any test; see tests/conftest.py)."""
