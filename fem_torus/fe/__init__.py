"""Axisymmetric membrane finite elements (placeholder while the package is assembled)."""
