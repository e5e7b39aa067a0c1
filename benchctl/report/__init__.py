"""Reporting: results.json, the Bode plot, tables."""
