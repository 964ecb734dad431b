"""The embodiment verdict of a run's candidates, and ``embodiment.json``.

For every checked candidate: the default embodiment's certificate and, where the default is not
collision-free (or always, with ``search="all"``), the search's; the embodiment chosen (the better
of the two); and the answer a designer reads: "buildable: certified clearance c, mass m, with
embodiment E", or "no collision-free embodiment found in this search space: best c, between these
parts, at this frame". Never "cannot be built": the search space is stated, the rest is unknown.

``embodiment.json`` (docs/CONVENTIONS.md): the options (the search space), and per candidate its
id and design fingerprint (which candidate of ``candidates.npz`` it belongs to), both embodiments'
certified clearances, the parts and time where each is smallest, masses, the chosen embodiment's
parameters and attachment points, and the work the search did. Lengths in metres (SI, converted
once here from the task's unit), masses in kg, times as phases of the motion and frames of the
sweep.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from embody.model import DEFAULT_RADII, MIN_HOUSING_RADII, Design, Embodiment, Radii, default_embodiment, structure
from embody.parts import Parts, embodiment_parts
from embody.search import DEFAULT_REACH, DEFAULT_WORK, SearchOptions, search
from embody.sweep import DEFAULT_FRAMES, Certificate, certify
from hands_kernel.errors import InputError
from hands_kernel.numbers import unit_factor

__all__ = ["EmbodyOptions", "Side", "CandidateEmbodiment", "EmbodimentReport", "embody_design", "FORMAT",
           "SEARCH_MODES", "DEFAULT_DENSITY"]

FORMAT = "binary-hands-embodiment/1"
#: Which candidates are searched: those whose default embodiment collides, all, or none.
SEARCH_MODES = ("colliding", "all", "none")
#: Aluminium, the usual material of hand prototypes (kg/m^3).
DEFAULT_DENSITY = 2700.0


@dataclass(frozen=True)
class EmbodyOptions:
    """The search space and the solids (relative sizes are fractions of the task's length scale):
    ``link_radius``, ``housing_radius``, ``palm_radius``; ``min_housing`` (housing radii, between
    the housing's end centres); ``reach`` (length scales); ``bends``; ``max_link_length`` (length
    scales, ``None``: none); ``max_mass`` (kg, ``None``: none); ``density`` (kg/m^3); ``work``
    (pair distances per design); ``time_budget`` (seconds per design, ``None``: none); ``seed``;
    ``frames`` per segment of the sweep; ``search`` (:data:`SEARCH_MODES`)."""

    link_radius: float = DEFAULT_RADII["link"]
    housing_radius: float = DEFAULT_RADII["housing"]
    palm_radius: float = DEFAULT_RADII["palm"]
    min_housing: float = MIN_HOUSING_RADII
    reach: float = DEFAULT_REACH
    bends: bool = False
    max_link_length: float | None = None
    max_mass: float | None = None
    density: float = DEFAULT_DENSITY
    work: int = DEFAULT_WORK
    time_budget: float | None = None
    seed: int = 0
    frames: int = DEFAULT_FRAMES
    search: str = "colliding"

    def __post_init__(self) -> None:
        for name in ("link_radius", "housing_radius", "palm_radius", "min_housing", "reach", "density"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) and v > 0):
                raise InputError(f"--{name.replace('_', '-')} {v!r}: must be a positive number")
        for name in ("max_link_length", "max_mass", "time_budget"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise InputError(f"--{name.replace('_', '-')} {v!r}: must be a positive number")
        if isinstance(self.work, bool) or not isinstance(self.work, (int, np.integer)) or self.work < 1:
            raise InputError(f"--work {self.work!r}: must be a positive integer (pair distances per design)")
        if self.search not in SEARCH_MODES:
            raise InputError(f"--search {self.search!r}: expected one of {', '.join(SEARCH_MODES)}")

    def radii(self, scale: float) -> Radii:
        return Radii.relative(scale, self.link_radius, self.housing_radius, self.palm_radius)

    def search_options(self, scale: float, unit: float) -> SearchOptions:
        """The search's options in task units (``unit``: metres per task unit)."""
        max_volume = None if self.max_mass is None else self.max_mass / self.density / unit ** 3
        return SearchOptions(reach=self.reach, bends=self.bends,
                             max_link_length=None if self.max_link_length is None else self.max_link_length * scale,
                             max_volume=max_volume, work=int(self.work), time_budget=self.time_budget,
                             seed=self.seed, frames=self.frames)

    def to_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass(frozen=True, eq=False)
class Side:
    """One embodiment of a candidate: ``embodiment``, its ``parts``, ``certificate`` and ``mass`` (kg)."""

    embodiment: Embodiment
    parts: Parts
    certificate: Certificate
    mass: float

    @property
    def buildable(self) -> bool:
        return self.certificate.clearance > 0.0

    def worst(self) -> tuple[str, str]:
        i, j = self.certificate.pair
        return (self.parts.name[i], self.parts.name[j]) if i >= 0 else ("", "")


@dataclass(frozen=True, eq=False)
class CandidateEmbodiment:
    """A candidate's embodiments: ``default``, ``searched`` (``None`` where not searched), the
    chosen one's name, and the search's work (``evaluations``, ``work`` pair distances, where it
    stopped)."""

    id: int
    fingerprint: str
    default: Side
    searched: Side | None
    evaluations: int = 0
    work: int = 0
    stopped_by: str | None = None
    seconds: float = field(default=0.0, compare=False)

    @property
    def chosen(self) -> Side:
        s = self.searched
        return s if s is not None and s.certificate.clearance > self.default.certificate.clearance else self.default

    @property
    def buildable(self) -> bool:
        return self.chosen.buildable


@dataclass(frozen=True, eq=False)
class EmbodimentReport:
    """Every checked candidate's :class:`CandidateEmbodiment`, the options and the task's unit."""

    candidates: list[CandidateEmbodiment]
    options: EmbodyOptions
    unit: float  # metres per task unit
    frames: int

    def verdict(self, c: CandidateEmbodiment) -> str:
        """The designer's one line for candidate ``c`` (module docstring)."""
        s = c.chosen
        mm = 1e3 * self.unit
        if s.buildable:
            return (f"buildable: certified clearance {s.certificate.clearance * mm:.3g} mm, mass {s.mass * 1e3:.4g} g, "
                    f"with the {s.embodiment.name} embodiment")
        a, b = s.worst()
        return (f"no collision-free embodiment found in this search space: best clearance "
                f"{s.certificate.clearance * mm:.3g} mm, between {a} and {b}, at frame "
                f"{self.frame_of(s.certificate.phase)}")

    def frame_of(self, phase: float) -> int:
        """The sweep frame nearest a phase of the motion (task position ``k`` at ``k - 1``)."""
        return int(round(phase * self.frames))

    @property
    def buildable(self) -> bool:
        return all(c.buildable for c in self.candidates)

    def _side(self, s: Side) -> dict:
        u = self.unit
        a, b = s.worst()
        c = s.certificate
        return {"embodiment": s.embodiment.name, "certified_clearance": c.clearance * u,
                "sampled_clearance": c.sampled * u, "closest_parts": [a, b], "phase": c.phase,
                "frame": self.frame_of(c.phase), "mass": s.mass, "buildable": s.buildable}

    def to_dict(self) -> dict:
        """``embodiment.json``'s content (module docstring)."""
        u = self.unit
        out = []
        for c in self.candidates:
            s = c.chosen
            e = s.embodiment
            names = s.parts.name
            parts = {names[n]: {"a": (s.parts.a[n] * u).tolist(), "b": (s.parts.b[n] * u).tolist(),
                                "radius": float(s.parts.radius[n] * u), "body": f"b{int(s.parts.body[n])}"}
                     for n in range(s.parts.count)}
            out.append({
                "id": c.id, "fingerprint": c.fingerprint, "chosen": e.name, "buildable": c.buildable,
                "verdict": self.verdict(c), "default": self._side(c.default),
                "searched": None if c.searched is None else self._side(c.searched),
                "parameters": {"t_out": (e.t_out * u).tolist(), "t_in": (e.t_in * u).tolist(),
                               "t_tip": (e.t_tip * u).tolist(),
                               "bend": None if not np.isfinite(e.bend).all() else (e.bend * u).tolist(),
                               "min_housing": e.min_housing * u,
                               "radii": {"link": e.radii.link * u, "housing": e.radii.housing * u,
                                         "palm": e.radii.palm * u}},
                "parts": parts,
                "search": {"evaluations": c.evaluations, "work": c.work, "stopped_by": c.stopped_by},
            })
        return {"format": FORMAT, "unit": "m", "frames_per_segment": self.frames, "options": self.options.to_dict(),
                "buildable": self.buildable, "candidates": out}


def embody_design(design: Design, cid: int, fingerprint: str, options: EmbodyOptions,
                  unit: str = "m") -> CandidateEmbodiment:
    """The embodiments of one design (module docstring): the default's certificate, and the search's
    where :attr:`EmbodyOptions.search` asks for it."""
    f = unit_factor(unit)
    radii = options.radii(design.scale)
    start = default_embodiment(design, radii, options.min_housing * radii.housing)
    t0 = time.perf_counter()
    _, parts, pairs = embodiment_parts(design, start)
    cert = certify(design, parts, pairs, start.t_in, options.frames)
    default = Side(start, parts, cert, _mass(parts, options.density, f))
    searched = None
    evaluations = work = 0
    stopped = None
    if options.search == "all" or (options.search == "colliding" and not default.buildable):
        res = search(design, start, options.search_options(design.scale, f))
        searched = Side(res.embodiment, res.parts, res.certificate, _mass(res.parts, options.density, f))
        evaluations, work, stopped = res.evaluations, res.work, res.stopped_by
    return CandidateEmbodiment(int(cid), fingerprint, default, searched, evaluations, work, stopped,
                               time.perf_counter() - t0)


def _mass(parts: Parts, density: float, unit: float) -> float:
    return float(parts.volume.sum()) * unit ** 3 * density


def embodiment_from_dict(entry: dict, design: Design, radii_unit: float) -> Embodiment:
    """The chosen embodiment of one ``embodiment.json`` entry, in task units (``radii_unit``:
    metres per task unit). :class:`InputError` naming the field for anything malformed."""
    p = entry.get("parameters")
    if not isinstance(p, dict):
        raise InputError("field 'parameters': expected an object")
    st = structure(design.topology)
    P, F = st.link_count, st.finger_count

    def arr(name, n):
        v = np.asarray(p.get(name), dtype=float) if isinstance(p.get(name), list) else None
        if v is None or v.shape != (n,) or not np.isfinite(v).all():
            raise InputError(f"field 'parameters.{name}': expected {n} finite numbers")
        return v / radii_unit

    bend = p.get("bend")
    if bend is None:
        b = np.full((P, 3), np.nan)
    else:
        b = np.asarray(bend, float) / radii_unit
        if b.shape != (P, 3) or not np.isfinite(b).all():
            raise InputError(f"field 'parameters.bend': expected {P} points of 3 finite numbers, or null")
    r = p.get("radii") or {}
    try:
        radii = Radii(float(r["link"]) / radii_unit, float(r["housing"]) / radii_unit, float(r["palm"]) / radii_unit)
        min_housing = float(p["min_housing"]) / radii_unit
    except (KeyError, TypeError, ValueError):
        raise InputError("field 'parameters.radii' / 'min_housing': expected numbers") from None
    if min(radii.link, radii.housing, radii.palm) <= 0 or not min_housing > 0:
        raise InputError("field 'parameters': radii and the housing length must be positive")
    return Embodiment(arr("t_out", P), arr("t_in", P), arr("t_tip", F), b, radii, min_housing,
                      str(entry.get("chosen", "searched")))
