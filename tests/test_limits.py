"""The one table of limits (hands_kernel.limits): its text in CONVENTIONS, its use by every
parser, and the refusals with an estimate before any work."""

from __future__ import annotations

import argparse
import math
import re
from pathlib import Path

import pytest
from conftest import run_cli

from binary_hands.cli import build_parser
from hands_kernel import limits
from hands_kernel.errors import InputError

ROOT = Path(__file__).resolve().parents[1]


def test_conventions_holds_the_table_itself():
    text = (ROOT / "docs" / "CONVENTIONS.md").read_text()
    assert limits.markdown_table() in text


def _actions(parser: argparse.ArgumentParser, prog: str = ""):
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            for name, sub in a.choices.items():
                yield from _actions(sub, f"{prog} {name}".strip())
        else:
            yield prog, a


def test_no_parser_takes_a_number_unchecked():
    """A numeric option goes through a row of the table (limits.arg), never a bare int or float."""
    bare = [(prog, a.option_strings) for prog, a in _actions(build_parser()) if a.type in (int, float)]
    # topology's family arguments are checked by synth.families (its MAX_STAGES and edge limits),
    # bench's by the benchmarks; both are reported, not run on a task.
    bare = [(p, o) for p, o in bare if not p.startswith(("topology", "bench"))]
    assert bare == []


@pytest.mark.parametrize("name, value, want", [
    ("--samples", "1e3", 1000), ("--samples", "1000", 1000), ("--density", "2700", 2700.0),
    ("--tol-rot", "3.141592653589793", math.pi), ("--payload", "0", 0.0), ("--seed", 0, 0),
])
def test_accepted_values(name, value, want):
    got = limits.check(name, value)
    assert got == want and type(got) is type(want)


@pytest.mark.parametrize("name, value, needle", [
    ("--samples", "1.5", "expected an integer"), ("--samples", "0", "at least 1"),
    ("--density", "1e308", "at most 100000 kg/m^3"), ("--density", "0", "positive"),
    ("--density", "\u0664", "ASCII digits"), ("--link-radius", "1e300", "at most 1"),
    ("--tol-pos", "nan", "finite"), ("--tol-pos", "-1e-9", "positive"), ("--tol-rot", "4", "at most pi"),
    ("--motion-top", "-1", "at least 0"), ("--duration", "1e9", "at most 3600 s"),
    ("screenshot --time", "1e300", "at most 1e+09"), ("screenshot --settle", "-1", "positive"),
    ("--workers", "100000", "at most 256"), ("--frames", True, "expected a number"),
])
def test_refused_values_name_option_value_and_range(name, value, needle):
    with pytest.raises(InputError) as e:
        limits.check(name, value)
    msg = str(e.value)
    assert msg.startswith(f"{name.split()[-1]} ") and needle in msg and "\n" not in msg


def test_byte_counts_are_written_as_people_read_them():
    assert limits.format_bytes(2 << 30) == "2 GiB"
    assert limits.format_bytes(1e12 * 2656) == "2.36 PiB"
    assert limits.format_bytes(512) == "512 B"


@pytest.mark.parametrize("argv, needle", [
    (["--tol-rot", "-1e-9"], "--tol-rot -1e-9: must be a positive number"),
    (["--tol-pos", "-inf"], "--tol-pos -inf: must be a finite number"),
    (["--motion-top", "-1"], "--motion-top -1: must be an integer, at least 0"),
    (["--frames", "0"], "--frames 0: must be an integer, at least 1 and at most 10000"),
])
def test_negative_and_bad_option_values_get_their_own_reason(capsys, tmp_path, argv, needle):
    """argparse (3.11) takes -1e-9 for an unknown option ("expected one argument"): not here."""
    code, _, err = run_cli(capsys, "replay", tmp_path / "none", *argv)
    assert code == 2 and err.count("\n") == 1 and needle in err, err


def test_estimates_are_refused_before_any_work(capsys, tmp_path, monkeypatch):
    from synth.families import binary_hand
    from synth.groundtruth import ground_truth_task
    from synth.solve import check_size
    from synth.task import task_from_dict

    # s = 7: the streamed solve's stage tables alone are terabytes; s = 6 fits (its --top 100 is
    # in the test suite and the benchmarks).
    s7 = task_from_dict(ground_truth_task(binary_hand(7).notation, seed=1)[0], "s7.json")
    with pytest.raises(InputError, match=r"s7\.json: s = 7 \(128 fingertips\) needs [0-9.]+ TiB for the stage "
                                         r"tables of its streamed solve"):
        check_size(s7, top=10, streamed=True)
    s6 = task_from_dict(ground_truth_task(binary_hand(6).notation, seed=1)[0], "s6.json")
    check_size(s6, top=100, streamed=True)
    with pytest.raises(InputError, match=r"--top 100000000000 needs [0-9.]+ PiB"):
        check_size(s6, top=100_000_000_000, streamed=True)
    # --workers: the machine's memory (here 16 GiB), before the spec is read or a cluster starts.
    from binary_hands.sweep import client

    monkeypatch.setattr(client, "machine_memory", lambda: 16 << 30)
    code, _, err = run_cli(capsys, "sweep", tmp_path / "spec.json", "-o", tmp_path / "o", "--workers", "256")
    assert code == 2 and re.search(r"--workers 256 needs 64 GiB .*this machine's memory is 16 GiB", err), err
