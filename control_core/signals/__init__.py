"""Surrogate motion signals: the trajectory CSV contract and built-in scenarios."""
