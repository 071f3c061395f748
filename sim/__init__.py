"""Simulation side: plant, scenarios, controller registry, closed loop, results, campaigns, CLI."""
