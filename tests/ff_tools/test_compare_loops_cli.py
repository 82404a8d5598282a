"""scripts/compare_loops.py --from-json: the table of earlier runs, one per profile."""

from __future__ import annotations

import json
import subprocess
import sys

from test_bench_loops_report import result

from support import ROOT

SCRIPT = [sys.executable, str(ROOT / "scripts/compare_loops.py")]


def test_runs_of_one_profile_each_make_one_table(tmp_path):
    ideal, conservative = result()["profiles"]
    for name, profile in (("i.json", ideal), ("c.json", conservative)):
        profile.update(logs=str(tmp_path), bag="")
        (tmp_path / name).write_text(json.dumps({"profiles": [profile]}))
    out = subprocess.run([*SCRIPT, "--from-json", str(tmp_path / "i.json"), "--from-json",
                          str(tmp_path / "c.json"), "--markdown", str(tmp_path / "t.md")],
                         capture_output=True, text=True, timeout=60, check=False)
    assert out.returncode == 0, out.stderr
    assert "profile ideal (command latency 0 ms)" in out.stdout
    assert "profile d71_conservative (command latency 50 ms)" in out.stdout
    table = (tmp_path / "t.md").read_text()
    assert table.startswith("| figure [target]; ideal \\| d71_conservative | streaming "
                            "(default) |")


def test_a_file_that_is_not_a_result_is_refused_by_name(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    out = subprocess.run([*SCRIPT, "--from-json", str(bad)], capture_output=True, text=True,
                         timeout=60, check=False)
    assert out.returncode == 1
    assert f"compare_loops: {bad} is not a --json output" in out.stderr


def test_contact_refuses_a_bad_stiffness_or_setting_before_any_cell_starts():
    for extra, words in ((["--stiffness", "0"], "--stiffness (0.0,) must be in (0, 1e7] N/m"),
                         (["--set", "contact_stiffness"], "is not NAME=VALUE")):
        out = subprocess.run([*SCRIPT, "--contact", *extra], capture_output=True, text=True,
                             timeout=60, check=False)
        assert out.returncode == 1, out.stdout
        assert words in out.stderr


def test_no_pushes_is_refused_before_any_cell_starts():
    out = subprocess.run([*SCRIPT, "--pushes", "0", "--mode", "auto", "--no-seed"],
                         capture_output=True, text=True, timeout=60, check=False)
    assert out.returncode == 1, out.stdout
    assert "compare_loops: --runs 0 must be >= 1" in out.stderr
