"""Printable prototypes of a run's designs: one watertight solid per rigid body, an assembly, a bill
of materials, and the checks that the parts are the hand the run validated (docs/CONVENTIONS.md,
Section 20). Below ``binary_hands`` in the layering: it builds on embody, drive, simgen, synth and
hands_kernel, and only the command line imports it."""
