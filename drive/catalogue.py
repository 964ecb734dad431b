"""The actuator catalogue: real drives with their datasheet figures, read strictly.

A catalogue is a JSON file (format ``binary-hands-actuators/1``, ``docs/CONVENTIONS.md``) with
one entry per actuator model. Every figure is SI: torques N m, speeds rad/s, masses kg, lengths
m, inertias kg m^2, volts. A figure the datasheet does not give is ``null`` (allowed only for the
continuous torque, the reflected inertia, the shaft axis and the source URL) and the entry's
``notes`` must then say why. Anything else is refused with one :class:`InputError` line naming
the file, the entry and the field.

The built-in catalogue is ``drive/data/actuators.json``; a user's own file in the same format is
read by the same :func:`load_catalogue`.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from hands_kernel.errors import InputError, short_repr
from hands_kernel.fileio import read_json

__all__ = ["FORMAT", "Source", "Actuator", "Catalogue", "load_catalogue", "parse_catalogue", "builtin_path"]

#: The format tag every catalogue file carries.
FORMAT = "binary-hands-actuators/1"

_TOP_KEYS = {"format", "description", "actuators"}
_REQUIRED = ("name", "stall_torque", "continuous_torque", "no_load_speed", "mass", "size", "shaft_axis",
             "reflected_inertia", "voltage", "source")
_OPTIONAL = ("kind", "size_axes", "datasheet", "notes", "coulomb_friction", "viscous_friction")
_NULLABLE = {"continuous_torque", "reflected_inertia", "shaft_axis"}
_SOURCE_KEYS = {"maker", "title", "url"}


@dataclass(frozen=True)
class Source:
    """Where an entry's figures come from: the ``maker``, the document ``title`` and its ``url``
    (``None`` where no address of the document is known; the entry's notes say so)."""

    maker: str
    title: str
    url: str | None


@dataclass(frozen=True)
class Actuator:
    """One actuator model, SI units.

    ``stall_torque`` (N m): the maker's stall (momentary maximum) torque at ``voltage`` (V);
    ``continuous_torque`` (N m, or ``None`` where the datasheet gives none): the rated torque it can
    deliver indefinitely; ``no_load_speed`` (rad/s) at ``voltage``; ``mass`` (kg); ``size`` (m) the
    body's box ``(a, b, c)`` in the datasheet's order ``size_axes`` (e.g. ``"W x H x D"``), with
    ``shaft_axis`` the index (0, 1, 2) of the output shaft's direction in it, or ``None``;
    ``reflected_inertia`` (kg m^2, or ``None``): rotor inertia times gear ratio squared, the inertia
    the joint feels; ``datasheet``: the figures as the datasheet prints them; ``notes``: why a
    figure is missing, how one was converted; ``coulomb_friction`` (N m) and ``viscous_friction``
    (N m s/rad) at the output, optional (datasheets rarely give them; ``None``: not known).
    """

    name: str
    kind: str
    stall_torque: float
    continuous_torque: float | None
    no_load_speed: float
    mass: float
    size: tuple[float, float, float]
    size_axes: str
    shaft_axis: int | None
    reflected_inertia: float | None
    voltage: float
    source: Source
    datasheet: str
    notes: str
    coulomb_friction: float | None = None
    viscous_friction: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """The entry as the catalogue file holds it."""
        return {"name": self.name, "kind": self.kind, "stall_torque": self.stall_torque,
                "continuous_torque": self.continuous_torque, "no_load_speed": self.no_load_speed,
                "mass": self.mass, "size": list(self.size), "size_axes": self.size_axes,
                "shaft_axis": self.shaft_axis, "reflected_inertia": self.reflected_inertia,
                "voltage": self.voltage, "datasheet": self.datasheet,
                "source": {"maker": self.source.maker, "title": self.source.title, "url": self.source.url},
                "notes": self.notes, "coulomb_friction": self.coulomb_friction,
                "viscous_friction": self.viscous_friction}


@dataclass(frozen=True)
class Catalogue:
    """The actuators of one catalogue file (``where``: the file, for messages), in file order."""

    actuators: tuple[Actuator, ...]
    where: str

    def __iter__(self) -> Iterator[Actuator]:
        return iter(self.actuators)

    def __len__(self) -> int:
        return len(self.actuators)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.actuators)

    def get(self, name: str, what: str = "actuator") -> Actuator:
        """The entry called ``name``; :class:`InputError` naming ``what`` and the catalogue otherwise."""
        for a in self.actuators:
            if a.name == name:
                return a
        raise InputError(f"{what} {short_repr(name)} is not in the actuator catalogue {self.where} "
                         f"({len(self.actuators)} entries, e.g. {short_repr(self.actuators[0].name)})")


def builtin_path() -> Path:
    """The path of the built-in catalogue, ``drive/data/actuators.json``."""
    return Path(str(resources.files("drive").joinpath("data/actuators.json")))


def load_catalogue(path: str | Path | None = None) -> Catalogue:
    """Read and check a catalogue file (``None``: the built-in one); :class:`InputError` on any fault."""
    p = builtin_path() if path is None else Path(path)
    return parse_catalogue(read_json(p, "actuator catalogue"), str(p))


def _number(where: str, field: str, value: object, *, positive: bool = True) -> float:
    # bool is an int to Python but never a figure of a datasheet
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"{where}: field {field!r}: expected a number, got {short_repr(value)}")
    v = float(value)
    if not math.isfinite(v) or (positive and v <= 0.0):
        raise InputError(f"{where}: field {field!r}: must be a positive finite number, got {short_repr(value)}")
    return v


def _text(where: str, field: str, value: object, *, allow_empty: bool = False) -> str:
    if not isinstance(value, str) or (not allow_empty and not value.strip()):
        raise InputError(f"{where}: field {field!r}: expected a non-empty string, got {short_repr(value)}")
    return value


def _entry(where: str, raw: object) -> Actuator:
    if not isinstance(raw, Mapping):
        raise InputError(f"{where}: expected an object, got {short_repr(raw)}")
    name = raw.get("name")
    if isinstance(name, str) and name.strip():
        where = f"{where} ({name})"
    unknown = sorted(set(raw) - set(_REQUIRED) - set(_OPTIONAL))
    if unknown:
        raise InputError(f"{where}: unknown field {unknown[0]!r} (known: {', '.join(_REQUIRED + _OPTIONAL)})")
    for key in _REQUIRED:
        if key not in raw:
            raise InputError(f"{where}: missing field {key!r}")
    name = _text(where, "name", raw["name"])
    stall = _number(where, "stall_torque", raw["stall_torque"])
    cont = None if raw["continuous_torque"] is None else _number(where, "continuous_torque",
                                                                 raw["continuous_torque"])
    if cont is not None and cont > stall:
        raise InputError(f"{where}: field 'continuous_torque': {short_repr(raw['continuous_torque'])} N m exceeds "
                         f"the stall torque {short_repr(raw['stall_torque'])} N m (stall is the maximum)")
    speed = _number(where, "no_load_speed", raw["no_load_speed"])
    mass = _number(where, "mass", raw["mass"])
    size_raw = raw["size"]
    if not isinstance(size_raw, list) or len(size_raw) != 3:
        raise InputError(f"{where}: field 'size': expected 3 lengths [a, b, c] in metres, got {short_repr(size_raw)}")
    size = tuple(_number(where, f"size[{i}]", v) for i, v in enumerate(size_raw))
    shaft = raw["shaft_axis"]
    if shaft is not None and (isinstance(shaft, bool) or not isinstance(shaft, int) or shaft not in (0, 1, 2)):
        raise InputError(f"{where}: field 'shaft_axis': expected 0, 1, 2 (an index into size) or null, "
                         f"got {short_repr(shaft)}")
    inertia = None if raw["reflected_inertia"] is None else _number(where, "reflected_inertia",
                                                                    raw["reflected_inertia"])
    voltage = _number(where, "voltage", raw["voltage"])
    src = raw["source"]
    if not isinstance(src, Mapping):
        raise InputError(f"{where}: field 'source': expected an object with maker, title, url, got {short_repr(src)}")
    if set(src) != _SOURCE_KEYS:
        extra, missing = sorted(set(src) - _SOURCE_KEYS), sorted(_SOURCE_KEYS - set(src))
        raise InputError(f"{where}: field 'source': " + (f"unknown field {extra[0]!r}" if extra
                                                          else f"missing field {missing[0]!r}"))
    url = src["url"]
    source = Source(_text(where, "source.maker", src["maker"]), _text(where, "source.title", src["title"]),
                    None if url is None else _text(where, "source.url", url))
    notes = _text(where, "notes", raw.get("notes", ""), allow_empty=True)
    missing_figures = [k for k in sorted(_NULLABLE) if raw[k] is None] + (["source.url"] if url is None else [])
    if missing_figures and not notes.strip():
        raise InputError(f"{where}: field {missing_figures[0]!r} is null: the entry's 'notes' must say why")
    friction = [None if raw.get(k) is None else _number(where, k, raw[k], positive=False)
                for k in ("coulomb_friction", "viscous_friction")]
    for k, v in zip(("coulomb_friction", "viscous_friction"), friction):
        if v is not None and v < 0.0:
            raise InputError(f"{where}: field {k!r}: must be 0 or more, got {short_repr(raw[k])}")
    return Actuator(name=name, kind=_text(where, "kind", raw.get("kind", "actuator")), stall_torque=stall,
                    continuous_torque=cont, no_load_speed=speed, mass=mass,
                    size=(size[0], size[1], size[2]),
                    size_axes=_text(where, "size_axes", raw.get("size_axes", "a x b x c")),
                    shaft_axis=shaft, reflected_inertia=inertia, voltage=voltage, source=source,
                    datasheet=_text(where, "datasheet", raw.get("datasheet", ""), allow_empty=True), notes=notes,
                    coulomb_friction=friction[0], viscous_friction=friction[1])


def parse_catalogue(data: object, where: str = "actuator catalogue") -> Catalogue:
    """Check a parsed catalogue document (``where`` names it in messages) and build the :class:`Catalogue`."""
    if not isinstance(data, Mapping):
        raise InputError(f"{where}: expected a JSON object with 'format' and 'actuators', got {short_repr(data)}")
    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        raise InputError(f"{where}: unknown top-level field {unknown[0]!r} (known: {', '.join(sorted(_TOP_KEYS))})")
    if data.get("format") != FORMAT:
        raise InputError(f"{where}: field 'format': expected {FORMAT!r}, got {short_repr(data.get('format'))}")
    if "description" in data:
        _text(where, "description", data["description"], allow_empty=True)
    entries = data.get("actuators")
    if not isinstance(entries, list):
        raise InputError(f"{where}: field 'actuators': expected a list of actuators, got {short_repr(entries)}")
    if not entries:
        raise InputError(f"{where}: field 'actuators': the catalogue is empty (at least one actuator is needed)")
    out: list[Actuator] = []
    seen: dict[str, int] = {}
    for i, raw in enumerate(entries):
        a = _entry(f"{where}: actuator {i}", raw)
        if a.name in seen:
            raise InputError(f"{where}: actuator {i}: field 'name': {a.name!r} repeats actuator {seen[a.name]}")
        seen[a.name] = i
        out.append(a)
    return Catalogue(tuple(out), where)
