"""Optimal-control side: UAV model, the NMPC problem description and its solver backends."""
