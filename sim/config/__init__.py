"""Scenario configuration: the declared tables, the TOML loader and the scheduled faults."""
