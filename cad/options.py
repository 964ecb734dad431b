"""The CAD's options and their defaults (no geometry imported: the command line reads them at start)."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["CadOptions", "DEFAULT_BORE", "DEFAULT_JOINT_CLEARANCE", "DEFAULT_PRINT_TOLERANCE", "DEFAULT_FRAMES"]

#: Default bore: this fraction of the housing's radius.
DEFAULT_BORE = 0.4
#: Default gap between a parent's part and its child's housing (mm).
DEFAULT_JOINT_CLEARANCE = 0.3
#: Default growth of holes and pockets for the printer (mm).
DEFAULT_PRINT_TOLERANCE = 0.15
#: Default frames per segment of the collision sweep (synth.motion's).
DEFAULT_FRAMES = 30


@dataclass(frozen=True)
class CadOptions:
    """``bore``: ``(value, "fraction" | "mm")`` (a fraction of each housing's radius, or a diameter
    in mm); ``joint_clearance``, ``print_tolerance`` (mm); ``density`` (kg/m^3, ``None``: the
    simulation's); ``frames`` per segment of the collision sweep."""

    bore: tuple[float, str] = (DEFAULT_BORE, "fraction")
    joint_clearance: float = DEFAULT_JOINT_CLEARANCE
    print_tolerance: float = DEFAULT_PRINT_TOLERANCE
    density: float | None = None
    frames: int = DEFAULT_FRAMES
