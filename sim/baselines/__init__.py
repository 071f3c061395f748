"""Baseline controllers (no optimization) that share the plant and the EIF with the NMPC."""
