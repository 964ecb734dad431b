"""Built-in example tasks: a typed registry for ``python -m validate run --example NAME`` and ``regress``.

Each example builds a task dictionary (the JSON of ``CONVENTIONS.md``). The ground-truth
examples are exact by construction (:func:`synth.groundtruth.ground_truth_task`: random axes
and angles with a fixed seed, positions 2.. by Eq. 1), so every synthesized candidate must
replay to machine precision; ``paper`` is the consistent version of the paper's Section 9
example (:func:`synth.paper.consistent_task`: Table 3's axes, S4..S7 pre-designed, poses made
exact by forward kinematics).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from hands_kernel.errors import InputError

__all__ = ["Example", "EXAMPLES", "DEFAULT_EXAMPLE", "get", "names", "SMALL_EXAMPLES"]


@dataclass(frozen=True)
class Example:
    """One built-in task. ``build()`` returns the task dictionary (fresh each call)."""

    name: str
    topology: str
    description: str
    build: Callable[[], dict]
    #: what builds the task, in canonical inputs only (the generator and its integers): the
    #: example's identity in its baseline. The task's floats are computed, so their last bits,
    #: and any hash of them, differ between CPUs and library builds.
    recipe: str
    #: small enough for the test suite's ``regress`` run (seconds, not minutes).
    small: bool = True
    #: length unit of the task (``CONVENTIONS``: m, cm or mm). The generated hands span 10-30
    #: units: as centimetres they are hand-sized, so the physics figures (masses, torques) read
    #: like those of a real prototype. The paper states no unit; it is read the same way.
    unit: str = "cm"

    @property
    def definition(self) -> dict:
        """The example's identity (:attr:`recipe`, topology, unit): what a baseline is keyed by."""
        return {"recipe": self.recipe, "topology": self.topology, "unit": self.unit}

    def task(self) -> dict:
        d = self.build()
        d.setdefault("name", self.name)
        d.setdefault("description", self.description)
        d.setdefault("unit", self.unit)
        return d


def _ground_truth(topology: str, seed: int) -> tuple[Callable[[], dict], str]:
    def build() -> dict:
        from synth.groundtruth import ground_truth_task

        task, _axes, _angles = ground_truth_task(topology, seed=seed)
        return task

    return build, f"synth.groundtruth.ground_truth_task({topology!r}, seed={seed})"


def _paper() -> dict:
    from synth import paper  # imported only when this example is asked for (scipy fit

    task, _axes, _angles = paper.consistent_task()
    return task


HAND4 = "2-(1-(1,1),1-(1,1))"
HAND8 = "2-(1-(1-(1,1),1-(1,1)),1-(1-(1,1),1-(1,1)))"

_REGISTRY: tuple[Example, ...] = (
    Example("hand4", HAND4, "random ground-truth wristed binary hand, s = 2, 4 fingertips (seed 4)",
            *_ground_truth(HAND4, 4)),
    Example("rr", "2", "the bare RR chain: one fingertip, two revolute joints (seed 2)",
            *_ground_truth("2", 2)),
    Example("pruned", "2-(1-(1,1),1)", "binary hand pruned by a pair: 3 fingertips (seed 3)",
            *_ground_truth("2-(1-(1,1),1)", 3)),
    Example("hand8", HAND8, "random ground-truth wristed binary hand, s = 3, 8 fingertips (seed 8)",
            *_ground_truth(HAND8, 8), small=False),
    Example("paper", HAND4,
            "the paper's Section 9 example, made exact (synth.paper.consistent_task; S4..S7 pre-designed)",
            _paper, "synth.paper.consistent_task()", small=False),
)

#: name -> example, in the registry's order.
EXAMPLES: dict[str, Example] = {e.name: e for e in _REGISTRY}
DEFAULT_EXAMPLE = "paper"  # the paper's own hand: of its four exact designs, one passes every physics check
SMALL_EXAMPLES = tuple(e.name for e in _REGISTRY if e.small)


def names() -> list[str]:
    return list(EXAMPLES)


def get(name: str) -> Example:
    """The example called ``name``; :class:`InputError` listing the known names otherwise."""
    try:
        return EXAMPLES[name]
    except KeyError:
        raise InputError(f"--example {name!r}: unknown example (known: {', '.join(EXAMPLES)})") from None
