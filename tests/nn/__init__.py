"""Tests of surfelcore.nn (a package, so its conftest does not shadow tests/conftest.py)."""
