"""The example scenarios shipped with the toolkit, found by name.

The paper's scenarios (``two_uavs``, ``three_uavs``, ``four_uavs``, ``five_uavs``, ...) are
installed with the package as ``uavtrack/examples/*.toml``; in a source checkout they are the
``examples/`` folder beside the package. So ``uavtrack run two_uavs`` and ``uavtrack bench`` work
after ``pip install .`` from any directory.
"""
from __future__ import annotations

from pathlib import Path

from ...core.errors import ConfigError, ScenarioNotFoundError


def examples_dir() -> Path:
    """The directory holding the bundled example scenarios (``two_uavs.toml``, ...).

    The installed package's ``uavtrack/examples``, else the ``examples/`` folder of the source
    checkout the package is imported from. ConfigError if neither holds them.
    """
    pkg = Path(__file__).resolve().parents[2]   # the installed uavtrack/, or a checkout's root
    for candidate in (pkg / "examples",):
        if (candidate / "two_uavs.toml").is_file():
            return candidate
    raise ConfigError(f"the bundled example scenarios are missing (looked in {pkg / 'examples'}); "
                      "reinstall uavtrack")


def example_scenarios() -> dict[str, Path]:
    """Name -> path of every bundled example scenario, sorted by name."""
    return {p.stem: p for p in sorted(examples_dir().glob("*.toml"))}


def resolve_scenario(name_or_path: str | Path) -> Path:
    """The scenario file meant by ``name_or_path``: an existing file, or a bundled example's name.

    ``"examples/two_uavs.toml"`` (an existing file) is returned as it is; ``"two_uavs"`` or
    ``"two_uavs.toml"``, if no such file exists here, is the bundled example. Anything else is a
    ConfigError naming the bundled examples.
    """
    p = Path(name_or_path)
    if p.exists():
        return p
    text = str(name_or_path)
    if "/" not in text and "\\" not in text:
        examples = example_scenarios()
        stem = text[:-5] if text.endswith(".toml") else text
        if stem in examples:
            return examples[stem]
        raise ScenarioNotFoundError(f"{text}: no such scenario file, and no bundled example of that name; "
                          f"bundled examples: {', '.join(examples)}")
    raise ScenarioNotFoundError(f"{p}: scenario file not found")
