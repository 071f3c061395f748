"""uavtrack: information-driven trajectory optimization of UAV teams tracking a ship at sea."""
from __future__ import annotations

from pathlib import Path as _Path

# Installed, the sub-packages ``uavtrack.estimation``, ``uavtrack.ocp`` and ``uavtrack.sim``
# sit inside this package. In a source checkout they are the folders beside this one.
_checkout = _Path(__file__).resolve().parent.parent
if not (_Path(__file__).resolve().parent / "ocp").is_dir() and (_checkout / "ocp" / "__init__.py").is_file():
    __path__.append(str(_checkout))
