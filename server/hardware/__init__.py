"""Couch drives and surrogate sources behind one interface (``base``), made by ``factory``."""
