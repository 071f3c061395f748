"""The flat Earth's error against the curved one (k = 4/3), for docs/three_d.md.

For ground ranges of 1 to 150 km and UAV heights of 100 to 3000 m: the slant range on both Earths
and their difference, the depression of the line of sight at the UAV on both and its difference
(in degrees and in units of the elevation sigma 0.3 deg), the slant range's information factor
``(ds/drho)^2`` on both, and the radar horizon of the curved Earth. All from estimation/earth.py.

    python benchmarks/earth_table.py --out docs/figures/three_d/earth_table.json
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from uavtrack.estimation.earth import effective_radius, elevation, gains_per_metre, slant_range  # noqa: E402
from uavtrack.estimation.horizon import horizon_distance  # noqa: E402

RANGES_KM = (1.0, 10.0, 50.0, 100.0, 113.0, 150.0)
HEIGHTS_M = (100.0, 500.0, 900.0, 3000.0)
SIGMA_ELEVATION_DEG = 0.3


def row(rho: float, h: float) -> dict:
    curved, flat = effective_radius(), None
    out = {"ground_range_km": rho / 1e3, "height_m": h,
           "visible": bool(rho <= float(horizon_distance(h)))}
    s_c, s_f = float(slant_range(rho**2, h, curved)), float(slant_range(rho**2, h, flat))
    e_c, e_f = -math.degrees(float(elevation(rho**2, h, curved))), -math.degrees(float(elevation(rho**2, h, flat)))
    g_c, g_f = (float(gains_per_metre(rho**2, h, r)[0]) * rho for r in (curved, flat))
    out.update(slant_range_curved_m=s_c, slant_range_flat_m=s_f, slant_range_flat_error_m=s_f - s_c,
               depression_curved_deg=e_c, depression_flat_deg=e_f, depression_flat_error_deg=e_f - e_c,
               depression_flat_error_sigmas=(e_f - e_c) / SIGMA_ELEVATION_DEG,
               range_information_factor_curved=g_c**2, range_information_factor_flat=g_f**2)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    rows = [row(r * 1e3, h) for r in RANGES_KM for h in HEIGHTS_M]
    lines = ["| ground range | height | seen (k = 4/3) | slant range, curved | flat minus curved | depression, curved "
             "| flat | flat minus curved (in sigma_e = 0.3 deg) | (ds/drho)^2 curved / flat |",
             "|---|---|---|---|---|---|---|---|---|"]
    for x in rows:
        lines.append(f"| {x['ground_range_km']:g} km | {x['height_m']:g} m | {'yes' if x['visible'] else 'no'} | "
                     f"{x['slant_range_curved_m']:.1f} m | {x['slant_range_flat_error_m']:+.2f} m | "
                     f"{x['depression_curved_deg']:.3f} deg | {x['depression_flat_deg']:.3f} deg | "
                     f"{x['depression_flat_error_deg']:+.3f} deg ({x['depression_flat_error_sigmas']:+.2f}) | "
                     f"{x['range_information_factor_curved']:.6f} / {x['range_information_factor_flat']:.6f} |")
    descend = {f"{h:g}": {"curved": row(112e3, h)["range_information_factor_curved"],
                          "flat": row(112e3, h)["range_information_factor_flat"]} for h in (930.0, 3000.0)}
    gain = {k: descend["930"][k] / descend["3000"][k] - 1.0 for k in ("curved", "flat")}
    lines += ["", "Slant-range information factor (ds/drho)^2 at 112 km, 3000 m -> 930 m: "
              + ", ".join(f"{k}: {descend['3000'][k]:.6f} -> {descend['930'][k]:.6f} ({100 * gain[k]:+.4f} %)"
                          for k in ("curved", "flat"))]
    md = "\n".join(lines) + "\n"
    print(md)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps({"command": "python benchmarks/earth_table.py "
                                              + " ".join(argv if argv is not None else sys.argv[1:]),
                                              "rows": rows, "descend_112km": descend, "descend_gain": gain,
                                              "table_markdown": md}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
