"""Planners the closed loop can fly: the registry, cruise, the NMPC backends and the LVFG baseline."""
