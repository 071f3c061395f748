"""Figures of one run and reports of campaigns."""
