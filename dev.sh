#!/usr/bin/env bash
# Set-up and entry point for a fresh checkout: creates (or reuses) .venv/ in the checkout,
# installs the project into it, then runs what was asked.
#   ./dev.sh example [NAME]   run the main job on a built-in example (default: the paper's Section 9 hand)
#   ./dev.sh test [PYTEST ARGS]  lint (ruff), type checks (mypy), then the test suite (on 2 xdist workers without
#                                arguments, BH_TEST_WORKERS to choose); without arguments also
#                                the portability pass (numerics tests with limited CPU dispatch)
#   ./dev.sh pictures         regenerate the README's pictures from the worked example
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
cd "$here"
py="${PYTHON:-python3}"
if ! "$py" -c 'import sys; sys.exit(sys.version_info < (3, 11))' 2>/dev/null; then
    echo "error: Python 3.11 or newer is needed (found: $("$py" --version 2>&1))" >&2
    exit 2
fi
if [ ! -x .venv/bin/python ]; then
    "$py" -m venv .venv
fi
# The stamp names what was installed and how: a change of either installs again.
stamp=.venv/.installed-$( { cat pyproject.toml; echo "editable_mode=compat"; } | sha1sum | cut -c1-12)
if [ ! -f "$stamp" ]; then
    echo "setting up .venv (first run, or pyproject.toml changed) ..." >&2
    # editable_mode=compat: a plain path entry in a .pth file, no import hook that site runs at
    # every start (setuptools' default editable finder imports importlib.metadata before any code
    # of the tool runs, a window in which Ctrl-C prints a traceback instead of one line).
    if ! .venv/bin/python -m pip install --quiet -e ".[test,dev]" --config-settings editable_mode=compat \
            > .venv/pip.log 2>&1; then
        cat .venv/pip.log >&2
        echo "error: installing the project into .venv failed (pip's output above)" >&2
        exit 2
    fi
    rm -f .venv/.installed-*
    touch "$stamp"
fi
cmd="${1:-example}"
shift || true
case "$cmd" in
    example)
        # Status 1 is the run's verdict (some candidate failed a check; the tables say which), not a
        # failure of the set-up or of the tool: the example has run to its end either way.
        status=0
        .venv/bin/binary-hands run --example "${1:-paper}" -o "runs/example-${1:-paper}" --force || status=$?
        if [ "$status" = 1 ]; then
            echo "example finished: verdict FAIL (exit status 1 of binary-hands run; see the tables above)" >&2
            exit 0
        fi
        exit "$status" ;;
    test)
        .venv/bin/ruff check .
        .venv/bin/mypy
        if [ "$#" = 0 ]; then
            # The whole suite on two worker processes (pytest-xdist): every core of a 2-core CI
            # runner; BH_TEST_WORKERS to choose (each worker peaks near 3 GB on the physics tests).
            .venv/bin/python -m pytest -n "${BH_TEST_WORKERS:-2}"
        else
            .venv/bin/python -m pytest "$@"
        fi
        if [ "$#" = 0 ]; then
            # The portability pass: the tests whose results depend on rounding, again with numpy's
            # CPU dispatch limited (its AVX-512 groups where the CPU has them, else its AVX2 group)
            # and OpenBLAS on another core's kernels: another machine's last bits, on this one.
            limited=$(.venv/bin/python - <<'PY'
try:
    from numpy._core._multiarray_umath import __cpu_dispatch__ as dispatch, __cpu_features__ as have
except ImportError:  # numpy < 2
    from numpy.core._multiarray_umath import __cpu_dispatch__ as dispatch, __cpu_features__ as have
found = [d for d in dispatch if have.get(d)]
wide = [d for d in found if "512" in d or d == "X86_V4"]
print(" ".join(wide or found))
PY
)
            case "$(uname -m)" in
                x86_64|amd64) core=Prescott ;;
                aarch64|arm64) core=ARMV8 ;;
                *) core= ;;
            esac
            echo "portability pass: NPY_DISABLE_CPU_FEATURES='$limited' OPENBLAS_CORETYPE='$core'" >&2
            NPY_DISABLE_CPU_FEATURES="$limited" OPENBLAS_CORETYPE="$core" \
                .venv/bin/python -m pytest -q -m "numerics and not slow" -p no:cacheprovider
        fi ;;
    pictures)
        # Headless rendering needs EGL (MuJoCo) and a Vulkan driver (rerun's viewer); Mesa's software
        # renderers serve where the machine has no GPU stack. Installed with apt when missing (as root).
        if ! ldconfig -p | grep -q 'libEGL.so.1' || ! ls /usr/share/vulkan/icd.d/lvp_icd* >/dev/null 2>&1; then
            if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
                apt-get update -qq && apt-get install -y -qq libegl1 libegl-mesa0 mesa-vulkan-drivers >/dev/null
            else
                echo "warning: no EGL or Vulkan driver found; install libegl1 libegl-mesa0 mesa-vulkan-drivers" >&2
            fi
        fi
        b=.venv/bin/binary-hands
        $b run --example paper -o runs/example-paper --force > /dev/null || [ $? = 1 ]
        # Into the run (the tool overwrites only files it wrote), then copied into the docs.
        $b screenshot runs/example-paper --model 0 -o runs/example-paper/simulation-model.png
        WGPU_BACKEND=vulkan $b screenshot runs/example-paper -o runs/example-paper/recording-rerun.png
        cp runs/example-paper/simulation-model.png runs/example-paper/recording-rerun.png docs/images/
        $b plot runs/example-paper > /dev/null
        cp runs/example-paper/plots/residuals.png docs/images/plot-residuals.png
        cp runs/example-paper/plots/physics.png docs/images/plot-physics.png
        echo "pictures: docs/images/simulation-model.png, recording-rerun.png, plot-physics.png, plot-residuals.png" ;;
    *) echo "usage: ./dev.sh example [NAME] | ./dev.sh test [PYTEST ARGS] | ./dev.sh pictures" >&2; exit 2 ;;
esac
