"""The ``uavtrack`` command line: one module per sub-command."""
