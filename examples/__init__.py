"""Worked examples: user systems written outside the catalog (see docs/systems.md)."""
