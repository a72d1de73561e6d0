"""Closed-loop simulation, its results, metrics and plots."""
