"""The footbench harness: the JSON the issue names, and a template's own landmarks."""
import json

import pytest

from footlandmarks import bench


def test_bench_writes_the_table_and_the_json_keys(standard_dir, tmp_path, capsys):
    out = tmp_path / "r.json"
    assert bench.main([standard_dir, "--methods", "ours,icp", "--resolution", "2k", "--cases", "2",
                       "--json", str(out), "--quiet", "--no-memory"]) == 0
    text = capsys.readouterr().out
    assert "landmark error, mm: mean / median" in text and "ours" in text and "icp" in text
    r = json.load(open(out))
    assert set(r) == {"ours", "icp"} and set(r["ours"]) == {"2k"}
    cell = r["ours"]["2k"]
    assert {"mean_mm", "median_mm", "failures", "seconds_median", "peak_mib", "per_case"} <= set(cell)
    assert set(cell["per_case"]) == {"case_000", "case_001"}
    assert {"error_mm", "seconds"} <= set(cell["per_case"]["case_000"])
    assert 0 < cell["mean_mm"] < 10 and cell["failures"] == 0
    case = cell["per_case"]["case_000"]           # and what the fit says of itself, per landmark
    assert set(case["distortion"]) == set(case["per_landmark_mm"]) and case["refit"] in ("", "kept", "dropped")
    assert case["repose"] in ("", "kept", "dropped") and case["bending"] > 0
    assert all(v >= 1.0 for v in case["distortion"].values())


def test_bench_takes_the_templates_landmarks_from_a_file(standard_dir, tmp_path, capsys):
    from footlandmarks.suite import source_template
    _, lm = source_template(standard_dir, "2k")
    moved = tmp_path / "moved.json"
    # every landmark 2 cm off along x: the errors say the file was used
    json.dump({"landmarks": {n: (p + [0.02, 0, 0]).tolist() for n, p in lm.items()}}, open(moved, "w"))
    out = tmp_path / "r.json"
    assert bench.main([standard_dir, "--methods", "ours", "--resolution", "2k", "--cases", "1",
                       "--landmarks", str(moved), "--json", str(out), "--quiet", "--no-memory"]) == 0
    assert json.load(open(out))["ours"]["2k"]["mean_mm"] > 12
    del lm["heel"]
    json.dump({"landmarks": {n: p.tolist() for n, p in lm.items()}}, open(moved, "w"))
    assert bench.main([standard_dir, "--landmarks", str(moved), "--cases", "1", "--quiet"]) == 2
    assert "missing ['heel']" in capsys.readouterr().err


def test_bench_refuses_an_unknown_method(standard_dir, capsys):
    with pytest.raises(SystemExit):
        bench.main([standard_dir, "--methods", "ours,nope"])
    assert "unknown method(s) ['nope']" in capsys.readouterr().err
