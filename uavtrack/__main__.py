"""``python -m uavtrack`` is the ``uavtrack`` command line."""
import sys

from uavtrack.sim.cli.main import main

if __name__ == "__main__":
    sys.exit(main())
