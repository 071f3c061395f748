"""``python -m sim`` is the ``uavtrack`` command line."""
import sys

from sim.cli import main

sys.exit(main())
