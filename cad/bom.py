"""The bill of materials: printed parts, and the hardware each joint takes, from small standard tables.

Per joint ``k``, the shaft is the standard size that fits the printed bore (:func:`shaft_for`: the
largest size of :data:`SHAFTS` not above the bore's diameter), its length the housing's whole
extent rounded up to the millimetre:

- shafts from 6 mm are ISO 7379 shoulder screws (shoulder ``d``, thread in :data:`SHAFTS`), below
  that ISO 8734 dowel pins of that diameter;
- bearings are the 68x thin-section deep-groove series of that bore (:data:`BEARINGS`: bore, outer
  diameter, width in mm, ISO 15 dimension series 18); where the outer diameter exceeds the
  housing's, the row says so;
- a passive joint takes two bearings (one at each end of its housing) and its shaft; an actuated
  joint its actuator (whose output carries one end), one idler bearing and the idler's shaft.

Hardware masses are left empty (the tables give sizes only), except the actuators' (datasheet).
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence

__all__ = ["BEARINGS", "SHAFTS", "shaft_for", "joint_hardware", "bom_csv", "BOM_COLUMNS"]

#: 68x series deep-groove ball bearings: ``{bore d: (name, outer D, width B)}`` (mm).
BEARINGS = {1.0: ("681", 3.0, 1.0), 1.5: ("681X", 4.0, 1.2), 2.0: ("682", 5.0, 1.5), 2.5: ("682X", 6.0, 1.8),
            3.0: ("683", 7.0, 2.0), 4.0: ("684", 9.0, 2.5), 5.0: ("685", 11.0, 3.0), 6.0: ("686", 13.0, 3.5),
            7.0: ("687", 14.0, 3.5), 8.0: ("688", 16.0, 4.0), 9.0: ("689", 17.0, 4.0), 10.0: ("6800", 19.0, 5.0),
            12.0: ("6801", 21.0, 5.0), 15.0: ("6802", 24.0, 5.0), 17.0: ("6803", 26.0, 5.0),
            20.0: ("6804", 32.0, 7.0)}
#: Shaft diameters (mm) and what they are: ISO 7379 shoulder screws (with their thread) from 6 mm,
#: ISO 8734 dowel pins below.
SHAFTS = {1.0: "ISO 8734 dowel pin", 1.5: "ISO 8734 dowel pin", 2.0: "ISO 8734 dowel pin",
          2.5: "ISO 8734 dowel pin", 3.0: "ISO 8734 dowel pin", 4.0: "ISO 8734 dowel pin",
          5.0: "ISO 8734 dowel pin", 6.0: "ISO 7379 shoulder screw M5", 8.0: "ISO 7379 shoulder screw M6",
          10.0: "ISO 7379 shoulder screw M8", 12.0: "ISO 7379 shoulder screw M10",
          15.0: "ISO 7379 shoulder screw M12 (16 mm shoulder: turn down)", 20.0: "ISO 7379 shoulder screw M16"}

BOM_COLUMNS = ("candidate", "item", "kind", "count", "material", "mass_g", "print_volume_cm3", "spec", "joints")


def shaft_for(bore_diameter: float) -> float | None:
    """The largest standard shaft diameter (mm) not above ``bore_diameter``; ``None`` below 1 mm."""
    fits = [d for d in SHAFTS if d <= bore_diameter + 1e-9]
    return max(fits) if fits else None


def joint_hardware(joint: int, bore_diameter: float, housing_diameter: float, extent: float,
                   actuator) -> list[tuple[str, str, int, float | None, str]]:
    """``(item, kind, count, mass_g, spec)`` rows of joint ``joint``'s hardware (module docstring);
    lengths in mm, ``actuator`` a :class:`drive.catalogue.Actuator` or ``None``."""
    d = shaft_for(bore_diameter)
    rows: list[tuple[str, str, int, float | None, str]] = []
    if actuator is not None:
        rows.append((actuator.name, "actuator", 1, actuator.mass * 1e3,
                     "size " + " x ".join(f"{1e3 * s:g}" for s in actuator.size) + " mm"))
    if d is None:
        rows.append((f"shaft {bore_diameter:.2f} mm", "shaft", 1, None, "no standard size below 1 mm: custom"))
        return rows
    length = math.ceil(extent)
    rows.append((f"{SHAFTS[d]} d{d:g} x {length} mm", "shaft", 1, None, f"bore {bore_diameter:.2f} mm"))
    name, outer, width = BEARINGS[d]
    fits = "" if outer <= housing_diameter else f"; outer {outer:g} mm exceeds the housing's {housing_diameter:.1f} mm"
    rows.append((f"bearing {name}", "bearing", 1 if actuator is not None else 2, None,
                 f"{d:g} x {outer:g} x {width:g} mm{fits}"))
    return rows


def bom_csv(rows: Sequence[dict]) -> str:
    """The rows (dicts of :data:`BOM_COLUMNS`) as CSV text."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=BOM_COLUMNS, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if r.get(k) is None else r[k]) for k in BOM_COLUMNS})
    return buf.getvalue()
