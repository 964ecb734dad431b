"""synth: topologies, solvability, and exact dimensional synthesis of wristed binary hands.

Stage 1 of the pipeline task -> synth -> simgen -> validate. Reads a task file (three poses per
fingertip), writes ``candidates.npz`` / ``candidates.json`` (see ``../shared/CONVENTIONS.md``).
"""

from .errors import HandError, InputError, SynthesisError, TaskError, TopologyError
from .topology import Topology, parse

__all__ = ["HandError", "InputError", "SynthesisError", "TaskError", "TopologyError", "Topology", "parse"]
