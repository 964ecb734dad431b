"""Plots (issue 16): the PNG files exist, are valid PNG images and show non-trivial content."""

from __future__ import annotations

import json
import struct
import zlib

import numpy as np
import pytest
from PIL import Image

from validate.__main__ import main
from validate.plots import plot_run, plot_sweep

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def assert_png_with_content(path, min_size=(300, 200)):
    """A valid PNG (signature, chunk CRCs, decodable) that is not blank: several colours, and
    at least 2 % of the pixels not the background."""
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE, f"{path}: not a PNG"
    i = 8
    kinds = []
    while i < len(data):
        assert i + 12 <= len(data), f"{path}: truncated"
        (n,) = struct.unpack(">I", data[i:i + 4])
        assert i + 12 + n <= len(data), f"{path}: truncated chunk"
        kind, body, crc = data[i + 4:i + 8], data[i + 8:i + 8 + n], data[i + 8 + n:i + 12 + n]
        assert struct.unpack(">I", crc)[0] == zlib.crc32(kind + body), f"{path}: bad CRC in {kind!r}"
        kinds.append(kind)
        i += 12 + n
    assert kinds[0] == b"IHDR" and kinds[-1] == b"IEND" and b"IDAT" in kinds
    with Image.open(path) as im:
        im.verify()
    with Image.open(path) as im:
        px = np.asarray(im.convert("RGB"))
    assert px.shape[1] >= min_size[0] and px.shape[0] >= min_size[1]
    packed = px.reshape(-1, 3).astype(np.uint32) @ np.array([65536, 256, 1], np.uint32)
    colours, counts = np.unique(packed, return_counts=True)
    assert len(colours) > 20, f"{path}: only {len(colours)} colours"
    assert 1 - counts.max() / counts.sum() > 0.02, f"{path}: nearly blank"


def test_the_png_check_can_fail(tmp_path):
    blank = tmp_path / "blank.png"
    Image.new("RGB", (640, 480), "white").save(blank)
    with pytest.raises(AssertionError, match="colours"):
        assert_png_with_content(blank)
    broken = tmp_path / "broken.png"
    broken.write_bytes(blank.read_bytes()[:-20])
    with pytest.raises(AssertionError, match="truncated"):
        assert_png_with_content(broken)


@pytest.fixture(scope="module")
def physics_report(example):
    """physics.json's content for the example's best two candidates, from the physics check itself."""
    from validate.physics import check_physics

    return check_physics(example, top=2).report.to_dict()


def _physics(report):
    return json.loads(json.dumps(report))


def test_run_plots(example, tmp_path, physics_report):
    paths = plot_run(example, tmp_path / "plots", physics=_physics(physics_report))
    assert [p.name for p in paths] == ["residuals.png", "metrics.png", "tolerance.png", "physics.png", "torques.png"]
    for p in paths:
        assert_png_with_content(p)
    # The plots and the manifest of the folder they were written to (made for them): no temporary left.
    assert sorted(x.name for x in (tmp_path / "plots").iterdir()) == sorted(
        [".binary-hands-run.json", *(p.name for p in paths)])
    # Without physics figures there is no physics plot; with RUN/physics.json there is.
    assert [p.name for p in plot_run(example, tmp_path / "none")] == ["residuals.png", "metrics.png", "tolerance.png"]


def test_run_plots_cli_and_errors(example, tmp_path, capsys, physics_report):
    import shutil

    from hands_kernel.rundir import RunDir

    run = tmp_path / "run"
    shutil.copytree(example, run)
    (run / "physics.json").write_text(json.dumps(_physics(physics_report)))
    # A report the run's manifest does not vouch for is not drawn ...
    assert main(["plot", str(run)]) == 2
    assert "physics.json: was not written by binary-hands" in capsys.readouterr().err
    RunDir(run).record(["physics.json"])  # ... one it does is (as physics records its own)
    assert main(["plot", str(run)]) == 0
    out = capsys.readouterr().out
    assert out.splitlines() == [f"plot: {run / 'plots' / n}"
                                for n in ("residuals.png", "metrics.png", "tolerance.png", "physics.png",
                                          "torques.png")]
    (tmp_path / "empty").mkdir()
    assert main(["plot", str(tmp_path / "empty")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"error: {tmp_path / 'empty' / 'validation.json'}: validation report not found"


def _sweep(tmp_path):
    d = tmp_path / "sweep"
    d.mkdir()
    rows = []
    for k, (topo, status, verdict) in enumerate([("2-(1,1)", "ok", "passed"), ("2-(1,1)", "ok", "failed"),
                                                 ("2-(1-(1,1),1-(1,1))", "ok", "passed"),
                                                 ("2-(1-(1,1),1-(1,1))", "error", None)]):
        rows.append({"name": f"t{k}", "hash": f"h{k}", "topology": topo, "kind": "family", "status": status,
                     "verdict": verdict, "noise": None, "match": None})
    rng = np.random.default_rng(0)
    for k in range(8):
        s = 1e-3 * (k + 1)
        rows.append({"name": f"p{k}", "hash": f"q{k}", "topology": "2-(1,1)", "kind": "perturbed", "status": "ok",
                     "verdict": "passed", "noise": {"sigma_position": s, "sigma_rotation": 2 * s},
                     "match": {"axis_distance": 3 * s * (1 + 0.1 * rng.standard_normal()),
                               "axis_angle": 0.5 * s, "rank_changed": False}})
    (d / "sweep.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (d / "sweep-summary.json").write_text(json.dumps({"perturbation": [
        {"base": "t0", "sigma_position": 8e-3, "sigma_rotation": 1.6e-2, "distance_per_sigma_position": 3.0,
         "angle_per_sigma_rotation": 0.25}]}))
    return d


def test_sweep_plots(tmp_path):
    d = _sweep(tmp_path)
    paths = plot_sweep(d)
    assert [p.name for p in paths] == ["verdicts.png", "perturbation.png"]
    for p in paths:
        assert_png_with_content(p)
    (d / "sweep.json").write_text("{}")
    assert main(["plot", str(d), "-o", str(tmp_path / "out")]) == 0
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [".binary-hands-run.json", "perturbation.png",
                                                                   "verdicts.png"]


def test_log_tick_labels_in_plain_text():
    from validate.figures import plain_log_label as _plain_log_label

    assert _plain_log_label(r"$\mathdefault{10^{-12}}$") == "10\u207b\u00b9\u00b2"
    assert _plain_log_label(r"$\mathdefault{10^{0}}$") == "10\u2070"
    assert _plain_log_label(r"$\mathdefault{2\times10^{3}}$") == "2\u00d710\u00b3"
    assert _plain_log_label(r"$\mathdefault{}$") == ""
    # Anything else stays mathtext (or plain) as given.
    assert _plain_log_label(r"$\mathdefault{10^{1.5}}$") == r"$\mathdefault{10^{1.5}}$"
    assert _plain_log_label("0.5") == "0.5"


def test_tolerance_plot_labels_every_candidate(tmp_path):
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    from validate.figures import bars as _bars
    from validate.figures import id_ticks as _id_ticks

    fig, ax = plt.subplots()
    k = np.arange(3)
    _bars(ax, k, [1e-3, 2e-2, 5.0], 0.4, "#1f77b4", "position")
    depth = _id_ticks(ax, k, ["7", "42", "123456"])
    ax.set_yscale("log")
    ax.autoscale_view()
    assert [t.get_text() for t in ax.texts] == ["7", "42", "123456"]
    assert all(t.get_rotation() == 90 for t in ax.texts)  # 6 digits do not fit under a bar pair
    assert depth > 6 * 4
    lo, hi = ax.get_ylim()
    assert lo < 1e-3 and hi > 5.0  # the collection's heights set the autoscaled limits
    (poly,) = ax.collections
    assert np.allclose(poly.get_paths()[2].vertices[:4], [[1.8, 0.0], [1.8, 5.0], [2.2, 5.0], [2.2, 0.0]])
    plt.close(fig)


def test_tolerance_chart_shows_the_best_candidates_in_rank_order(tmp_path, monkeypatch):
    # A hand of 256 candidates: the chart has TOLERANCE_BARS bar pairs, the best in rank order
    # (validation.json's order), and says how many of how many it shows.
    from binary_hands.cli import main as run_main
    from synth.families import binary_hand
    from synth.groundtruth import ground_truth_task
    from validate import plots

    task = tmp_path / "s3.json"
    task.write_text(json.dumps(ground_truth_task(binary_hand(3), 0)[0]))
    run = tmp_path / "run"
    assert run_main(["run", str(task), "-o", str(run), "--no-physics", "--no-record", "--models-top", "0",
                     "--no-progress"]) == 0
    seen = {}
    ticks = plots._id_ticks

    def record(ax, k, labels):
        seen["labels"], seen["ax"] = labels, ax
        return ticks(ax, k, labels)
    monkeypatch.setattr(plots, "_id_ticks", record)
    plot_run(run, tmp_path / "plots")
    listed = [str(e["id"]) for e in json.loads((run / "validation.json").read_text())["candidates"]]
    assert len(listed) == 256 and seen["labels"] == listed[:plots.TOLERANCE_BARS]
    assert f"best {plots.TOLERANCE_BARS} of 256" in seen["ax"].get_title()
    assert_png_with_content(tmp_path / "plots" / "tolerance.png")


def test_log_axes_have_minor_ticks_over_a_few_decades_only():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    from validate.figures import MINOR_TICK_DECADES
    from validate.figures import log_axis as _log_axis

    fig, (wide, narrow) = plt.subplots(1, 2)
    for ax, hi in ((wide, 10.0 ** (MINOR_TICK_DECADES + 6)), (narrow, 10.0 ** (MINOR_TICK_DECADES - 1))):
        ax.plot([1.0, hi], [1.0, 2.0])
        _log_axis(ax, "x")
    fig.canvas.draw()
    assert len(wide.xaxis.get_minorticklocs()) == 0 and len(wide.xaxis.get_majorticklocs()) > 3
    minor = narrow.xaxis.get_minorticklocs()
    assert len(minor) >= 8 * (MINOR_TICK_DECADES - 1) and np.all((minor > 0) & np.isfinite(minor))
    plt.close(fig)
