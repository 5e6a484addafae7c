"""Figures (matplotlib) for every stage."""
