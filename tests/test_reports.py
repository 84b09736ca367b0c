"""Reports: predictions and their metrics, the verdict gate, paths, and the pages in a browser."""

from __future__ import annotations

import importlib.util
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pipeline.calibration.predict import _summarise, aggregate, metrics_frame
from pipeline.calibration.report import constraint
from pipeline.io import shown_path
from pipeline.plots import _legs

ROOT = Path(__file__).resolve().parents[1]


def _pred(name: str, good: np.ndarray, offset: float = 0.0) -> dict:
    rng = np.random.default_rng(0)
    x = np.linspace(0, 0.1, 11)
    data = 100 * x / (0.01 + x)
    means = {"q": data[None, :] + offset + rng.normal(size=(len(good), 11))}
    row = {"test": name, "kind": "drained_triaxial", "p0_kpa": 100.0, "e0": 0.8,
           "channels": ("q",), "eps_a": x, "failed_share": float(1 - good.mean())}
    return _summarise(row, ("q",), {"q": data}, means, {"q": np.full(len(good), 2.0)},
                      good, rng)


def test_rmse_of_a_known_offset_and_the_band_order():
    good = np.ones(400, bool)
    p = _pred("a", good, offset=5.0)
    # the median of draws scattered (sd 1) about data + 5 is data + 5 to within ~0.1
    assert p["q_rmse"] == pytest.approx(5.0, abs=0.2)
    assert p["q_rel_rmse"] == pytest.approx(p["q_rmse"] / np.max(p["q_data"]))
    assert np.all(p["q_lo"] < p["q_model_lo"]) and np.all(p["q_model_hi"] < p["q_hi"])


def test_a_test_failing_in_every_draw_counts_as_failed():
    ok = _pred("ok", np.ones(50, bool))
    dead = _pred("dead", np.zeros(50, bool))
    assert dead["q_rmse"] == np.inf and dead["q_coverage"] == 0.0
    m = metrics_frame([ok, dead], fitted={"ok"})
    agg = aggregate(m)
    assert agg["tests_failed_heldout"] == 1 and agg["tests_heldout"] == 1
    assert agg["stress_rmse_heldout_kpa"] == np.inf  # not NaN, not left out
    assert agg["stress_coverage_heldout"] == 0.0
    assert np.isfinite(agg["stress_rmse_fit_kpa"])


def test_bands_are_filled_leg_by_leg_on_an_unload_reload_path():
    x = np.array([0, 1, 2, 3, 2.5, 2, 2.5, 3, 4.0])
    legs = _legs(x)
    assert [(s.start, s.stop) for s in legs] == [(0, 4), (3, 6), (5, 9)]
    for s in legs:
        assert np.all(np.diff(x[s]) > 0) or np.all(np.diff(x[s]) < 0)


def test_constrained_is_said_only_of_a_passing_run():
    passed, failed = {"verdict": "pass"}, {"verdict": "fail"}
    assert constraint(0.1, passed) == {"constraint": "data", "constrained_by_data": True}
    assert constraint(0.9, passed)["constraint"] == "prior"
    assert constraint(0.1, failed)["constrained_by_data"] is False
    assert "not assessed" in constraint(0.1, failed)["constraint"]


def test_shown_paths_are_never_absolute(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "jobs").mkdir()
    assert shown_path(tmp_path / "jobs" / "a.toml") == "jobs/a.toml"
    # outside the job's folder but inside the working directory: relative to the latter
    assert shown_path(tmp_path / "data" / "c.csv", tmp_path / "jobs") == "data/c.csv"
    assert shown_path("/somewhere/else/x.csv") == "x.csv"
    assert not shown_path("/somewhere/else/x.csv", tmp_path).startswith("/")


def test_committed_reports_carry_no_machine_paths():
    files = subprocess.run(["git", "ls-files", "reports"], cwd=ROOT, capture_output=True,
                           text=True, check=True).stdout.split()
    text_files = [f for f in files if f.endswith((".html", ".json", ".csv", ".md"))]
    assert text_files
    for f in text_files:
        text = (ROOT / f).read_text(errors="replace")
        for root in ("/tmp/", "/work/", "/home/", "/root/"):
            assert root not in text, f"{f} names {root}"


def test_kfs_index_opens_with_the_short_answer_and_compact_table():
    from pipeline.studies.literature import compact_table, index_html, short_answer

    rows = pd.read_csv(ROOT / "reports" / "kfs" / "jobs.csv")
    cmp = pd.read_csv(ROOT / "reports" / "kfs" / "comparison.csv")
    page = index_html(rows, cmp)
    assert page.index("Short answer") < page.index("All numbers")
    assert "NaN" not in page.split("All numbers")[0]
    lines = short_answer(rows, cmp)
    n_pass = int((rows.verdict == "pass").sum())
    assert lines[0].startswith(f"{n_pass} of {len(rows)} calibrations pass")
    table = compact_table(rows, cmp)
    assert len(table) == len(rows) and len(table.columns) <= 9


def _browser_ready() -> bool:
    return (importlib.util.find_spec("playwright") is not None
            and any(shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome")))


browser = pytest.mark.skipif(not _browser_ready(), reason="needs Chromium and playwright")


@browser
def test_check_html_finds_a_missing_image_and_a_broken_link(tmp_path):
    good = tmp_path / "good.html"
    good.write_text("<html><body><p>fine</p><a href='#x'>top</a></body></html>")
    bad = tmp_path / "bad.html"
    bad.write_text("<html><body><img src='nothere.png'><a href='gone.html'>x</a></body></html>")
    script = ROOT / "scripts" / "check_html.py"
    ok = subprocess.run([sys.executable, str(script), str(good)], capture_output=True,
                        text=True, timeout=120)
    assert ok.returncode == 0, ok.stdout + ok.stderr
    res = subprocess.run([sys.executable, str(script), str(bad)], capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 1
    assert "image not rendered: nothere.png" in res.stdout
    assert "broken link gone.html" in res.stdout


@browser
@pytest.mark.slow
def test_every_committed_page_renders_in_a_browser():
    res = subprocess.run([sys.executable, str(ROOT / "scripts" / "check_html.py")],
                         capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert res.returncode == 0, res.stdout + res.stderr


def test_kfs_compact_table_says_how_a_job_failed():
    from pipeline.studies.literature import compact_table

    rows = pd.DataFrame([{"job": "kfs-drained-critical", "set": "drained", "model": "critical",
                          "verdict": "failed: stuck sampler", "failed": "NUTS is stuck"},
                         {"job": "kfs-drained-seed", "set": "drained", "model": "seed",
                          "verdict": "failed: no finite posterior", "failed": "x"}])
    table = compact_table(rows, pd.DataFrame())
    assert list(table.verdict) == ["stuck sampler", "no finite posterior"]


def test_short_answer_ranks_within_one_loo_unit():
    from pipeline.studies.literature import short_answer

    rows = pd.DataFrame({
        "job": ["a", "b", "c"], "set": ["s"] * 3, "model": ["new", "old", "newer"],
        "verdict": ["fail"] * 3, "stress_rel_rmse_fit_median": [0.05, 0.5, 0.07],
        "stress_rel_rmse_heldout_median": [0.06, 0.6, 0.09], "tests_failed_heldout": [0] * 3})
    cmp = pd.DataFrame({"set": ["s"] * 3, "model": ["new", "old", "newer"],
                        "rank": [0, 0, 1], "elpd_diff": [0.0, 0.0, -12.0],
                        "dse": [0.0, float("nan"), 4.0], "loo_unit": ["test", "point", "test"]})
    line = short_answer(rows, cmp)[1]
    # the earlier version's point-wise LOO (rank 0 of its own unit) is not the runner-up
    assert "<b>new</b> over newer by 12 +- 4" in line and "old" not in line
    alone = short_answer(rows[rows.model != "newer"], cmp[cmp.model != "newer"])[1]
    assert "only run with whole-test LOO" in alone and "5 %" in alone
