"""``docs/scenarios.md``, written from the table declarations: ``python -m uavtrack.sim.config.docs [--check]``.

Every key, type, default, bound and one-line meaning in that page comes from the models that
validate a scenario, so the page cannot drift from the loader (a test checks that the committed
page is what this module writes).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ...core.settings import markdown_table
from ...estimation.sensors import SensorModel
from ...ocp.backends import available_backends, backend_class
from .tables import (ControllerTable, DropoutFault, FilterTable, FleetTable, OutlierFault,
                                        RunTable, TargetTable, ThreeDTable, UAVStart)
from ..planners.registry import known_sections

PAGE = Path(__file__).resolve().parents[2] / "docs" / "scenarios.md"


def render() -> str:
    """The page, as markdown."""
    out = ["# Scenario files: every key",
           "",
           "A scenario is a TOML file; `examples/two_uavs.toml` is an annotated one. This page lists every "
           "key the loader accepts, with its type, default, allowed range and meaning. Units: metres, "
           "seconds and radians unless a key says `_deg`. Any mistake is reported when the file is loaded, "
           "all at once, one line each, naming the file, the table, the key, the value and what is allowed.",
           "",
           "It is written from the declarations that validate the files "
           "(`python -m uavtrack.sim.config.docs > docs/scenarios.md`).",
           ""]

    def section(title: str, model, note: str = "", extra=None) -> None:
        out.extend([f"## {title}", ""])
        note = note.split(": ", 1)[1] if note.startswith("``") and ": " in note else note
        if note:
            out.extend([note[0].upper() + note[1:], ""])
        out.extend([markdown_table(model, extra), ""])

    section("Top level", RunTable)
    section("`[target]`", TargetTable, (TargetTable.__doc__ or "").strip())
    section("`[filter]`", FilterTable, (FilterTable.__doc__ or "").strip())
    section("`[sensor]`", SensorModel, "Every UAV's sensor; a `[uav.sensor]` table overrides any key for one UAV.")
    section("`[fleet]`", FleetTable, (FleetTable.__doc__ or "").strip())
    section("`[[uav]]`", UAVStart, "One table per UAV, in order (the first is UAV 1). Any `[fleet]` key overrides "
            "the fleet's value for this UAV, and a `sensor` sub-table the `[sensor]` keys.",
            {"any [fleet] key": "see `[fleet]` | | | this UAV's own value",
             "sensor": "table | | | this UAV's own `[sensor]` keys"})
    section("`[controller]`", ControllerTable, (ControllerTable.__doc__ or "").strip())
    section("`[[fault]]` with `kind = \"dropout\"`", DropoutFault, (DropoutFault.__doc__ or "").strip())
    section("`[[fault]]` with `kind = \"outlier\"`", OutlierFault, (OutlierFault.__doc__ or "").strip())
    section("`[three_d]`", ThreeDTable, " ".join((ThreeDTable.__doc__ or "").split("\n\n")[0].split()).strip())
    for name, entry in known_sections().items():
        section(f"`[{name}]`", entry.model, (entry.model.__doc__ or "").strip().splitlines()[0])
    for name in available_backends():
        model = backend_class(name).options_model
        if model is not None:
            section(f"`[nmpc.options.{name}]`", model, (model.__doc__ or "").strip().splitlines()[0])
    out.append("The CasADi backends (`ipopt`, `fatrop`, `sqpmethod`) take `verbose`, `jit`, `codegen` and "
               "any option of the solver itself in `[nmpc.options.<backend>]`, checked by the solver when "
               "the backend is built (see `docs/nmpc.md`).")
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m uavtrack.sim.config.docs", description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help=f"exit 1 if {PAGE.name} differs from the declarations")
    args = parser.parse_args(argv)
    text = render()
    if args.check:
        same = PAGE.is_file() and PAGE.read_text() == text
        print(f"{PAGE}: {'up to date' if same else 'differs from the declarations'}")
        return 0 if same else 1
    sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
