"""Optional dependencies: imported where a feature needs them, with one clear line when missing."""
from __future__ import annotations

import importlib
from types import ModuleType

from .errors import MissingDependency

__all__ = ["MissingDependency", "require"]


def require(module: str, extra: str, feature: str) -> ModuleType:
    """Import ``module`` for ``feature``, or raise :class:`MissingDependency` naming the extra.

    Example: ``require("xarray", "data", "RunResult.to_xarray()")`` raises, when xarray is
    missing, ``RunResult.to_xarray() needs xarray, which is not installed; install it with
    pip install 'uavtrack[data]'``.
    """
    try:
        return importlib.import_module(module)
    except ImportError:
        top = module.split(".")[0]
        raise MissingDependency(f"{feature} needs {top}, which is not installed; install it with "
                                f"pip install 'uavtrack[{extra}]'") from None
