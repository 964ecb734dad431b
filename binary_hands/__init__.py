"""binary_hands: the application layer of the binary-hands tool, above the three stages.

The stages are ``synth`` (the mathematics: tasks, topologies, exact synthesis), ``simgen``
(MuJoCo models) and ``validate`` (simulation checks, recordings); the shared kernel below them
is ``hands_kernel``. This package orchestrates them: the one command line
(:mod:`binary_hands.cli`), the whole pipeline (:mod:`binary_hands.pipeline`), the built-in
examples and their regression baselines, sweeps on Dask and the benchmarks.
"""

from __future__ import annotations

# Nothing is imported here at import time: the command line installs its Ctrl-C handling first
# (binary_hands.cli.main), and everything this package needs comes after it.


def __getattr__(name: str) -> str:
    if name == "__version__":  # read from the installed metadata when asked (importlib.metadata is slow)
        from importlib import metadata

        try:
            return metadata.version("binary-hands")
        except metadata.PackageNotFoundError:  # a checkout on sys.path without an install
            return "0.2.0"
    raise AttributeError(f"module 'binary_hands' has no attribute {name!r}")


def check_validate_package() -> None:
    """Refuse to run on a foreign top-level ``validate`` module.

    The stage package's name is shared with other distributions' modules (configobj installs a
    ``validate.py`` that can shadow or overwrite it); importing the wrong one would fail later
    with a confusing error, so say so now.
    """
    import validate

    if getattr(validate, "__binary_hands_stage__", None) != "validate":
        where = getattr(validate, "__file__", "?")
        raise ImportError(
            f"the module 'validate' found at {where} is not binary-hands' validate stage (another "
            f"distribution, e.g. configobj, installs a 'validate' module); reinstall binary-hands "
            f"(pip install --force-reinstall -e .) or remove the other module from this environment")

