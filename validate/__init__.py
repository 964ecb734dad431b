"""validate: MuJoCo replay, residuals, recordings, the whole pipeline, sweeps.

Stage 3 of the pipeline task -> synth -> simgen -> validate. ``python -m validate replay
runs/NAME`` replays a run directory's candidates in MuJoCo and writes ``validation.json``;
``python -m validate run`` runs synth, simgen and validate in sequence; ``regress`` compares the
built-in examples with stored baselines; ``bench`` measures the in-place batch path.
"""
