"""The batch command end to end, as a user runs it: a subprocess, `python -m footlandmarks`
with the bpy module, or `blender -b --python scripts/blender_cli.py --` inside a real Blender."""
import csv
import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from tests.blender.conftest import blender_binary

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def cli_command():
    """How a user starts the command line here: inside a real Blender through the binary and
    scripts/blender_cli.py, as README says; with the bpy module `python -m footlandmarks`."""
    if blender_binary():
        return [blender_binary(), "-b", "--python", os.path.join(REPO, "scripts", "blender_cli.py"), "--"]
    return [sys.executable, "-m", "footlandmarks"]


def run_cli(*args, cwd, **env):
    env = dict(os.environ, PYTHONPATH=REPO, **env)
    return subprocess.run([*cli_command(), *args], capture_output=True,
                          text=True, cwd=cwd, env=env, timeout=300)


def test_batch_three_scans_one_broken(tmp_path, standard_dir):
    scans = tmp_path / "scans"
    scans.mkdir()
    for cid in ("case_010", "case_011"):
        shutil.copy(os.path.join(standard_dir, "cases", cid + ".ply"), scans / (cid + ".ply"))
    (scans / "broken.stl").write_bytes(b"solid nothing here\n")
    src = os.path.join(standard_dir, "source")
    out = tmp_path / "out"
    tmp = tmp_path / "tmp"              # Blender's temporary folder goes under TMPDIR
    tmp.mkdir()
    p = run_cli("batch", "--template", os.path.join(src, "template_2k.ply"),
                "--landmarks", os.path.join(src, "template_landmarks.json"),
                "--scans", str(scans), "--out", str(out), "--iterations", "4", "--blend", cwd=tmp_path,
                TMPDIR=str(tmp))
    assert p.returncode == 1, p.stderr[-2000:]              # one scan failed -> non-zero exit
    assert os.listdir(tmp) == []        # its session folder ("blender_XXXXXX") removed on exit
    assert "broken: ERROR" in p.stdout and "STL" in p.stdout
    assert "Traceback" not in p.stdout + p.stderr
    assert "2 of 3 scans done" in p.stdout
    for cid in ("case_010", "case_011"):
        lm = json.loads((out / f"{cid}.landmarks.json").read_text())["landmarks"]
        truth = json.loads(open(os.path.join(standard_dir, "cases", cid + ".json")).read())["landmarks"]
        err = np.mean([np.linalg.norm(np.subtract(lm[n], truth[n])) for n in truth]) * 1000
        assert err < 10.0
        assert (out / f"{cid}.landmarks.csv").read_text().startswith(
            "name,x,y,z,distance_to_scan,in_scan,distortion,distorted")
    rows = list(csv.DictReader(open(out / "summary.csv")))
    assert [r["scan"] for r in rows] == ["broken", "case_010", "case_011"]
    assert rows[0]["status"] == "error" and rows[0]["error"]
    assert rows[1]["status"] == "ok" and float(rows[1]["seconds"]) > 0 and rows[1]["heel_x"]
    assert 0.2 < float(rows[1]["measure_foot_length"]) < 0.32 and rows[1]["side"] == "same"
    assert float(rows[1]["heel_distortion"]) >= 1.0 and rows[1]["heel_distorted"] == "0"
    assert rows[1]["refit"] in ("", "kept", "dropped")
    assert rows[1]["repose"] in ("", "kept", "dropped")
    assert (out / "results.blend").is_file()


def test_batch_both_feet_writes_one_file_per_foot(tmp_path, standard_dir):
    """A scan holding two feet (here apart) gives the template-side foot as <scan>.landmarks.*
    and, with --both-feet, the other as <scan>.other_foot.landmarks.*, each its own row;
    every landmark near its own foot's truth, and one-foot scans are run once."""
    from footlandmarks.core.meshio import read_mesh, write_ply
    scans = tmp_path / "scans"
    scans.mkdir()
    case = lambda cid: (read_mesh(os.path.join(standard_dir, "cases", cid + ".ply")).vertices,   # noqa: E731
                        json.loads(open(os.path.join(standard_dir, "cases", cid + ".json")).read())["landmarks"])
    a, ta = case("case_004")
    b, tb = case("case_011")
    shift = a.mean(0) - b.mean(0) + [0.15, 0.15, 0.0]
    write_ply(str(scans / "pair.ply"), np.vstack([a, b + shift]))
    shutil.copy(os.path.join(standard_dir, "cases", "case_010.ply"), scans / "single.ply")
    src = os.path.join(standard_dir, "source")
    out = tmp_path / "out"
    p = run_cli("batch", "--template", os.path.join(src, "template_2k.ply"),
                "--landmarks", os.path.join(src, "template_landmarks.json"),
                "--scans", str(scans), "--out", str(out), "--both-feet", cwd=tmp_path)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    rows = list(csv.DictReader(open(out / "summary.csv")))
    assert [r["scan"] for r in rows] == ["pair", "pair.other_foot", "single"]
    assert all(r["status"] == "ok" for r in rows)
    assert [r["feet_in_scan"] for r in rows] == ["2", "2", "1"]
    feet = {"a": ta, "b": {k: np.add(v, shift) for k, v in tb.items()}}
    got = []
    for stem in ("pair", "pair.other_foot"):
        lm = json.loads((out / f"{stem}.landmarks.json").read_text())["landmarks"]
        err = {k: np.mean([np.linalg.norm(np.subtract(lm[n], t[n])) for n in t]) * 1000 for k, t in feet.items()}
        got.append(min(err, key=err.get))
        assert min(err.values()) < 6.0, err
    assert sorted(got) == ["a", "b"]                               # one file per foot
    assert not (out / "single.other_foot.landmarks.json").exists()


def test_batch_with_a_blend_template(tmp_path, standard_dir):
    import bpy
    from footlandmarks import convert
    from footlandmarks.core.meshio import read_mesh
    from footlandmarks.core.landmarks import read_landmarks
    src = os.path.join(standard_dir, "source")
    m = read_mesh(os.path.join(src, "template_2k.ply"))
    tmpl = convert.object_from_numpy("my_template", m.vertices, m.faces, bpy.context.scene.collection)
    convert.add_landmark_empties(tmpl, read_landmarks(os.path.join(src, "template_landmarks.json")),
                                 bpy.context.scene.collection)
    blend = tmp_path / "template.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    scans = tmp_path / "scans"
    scans.mkdir()
    shutil.copy(os.path.join(standard_dir, "cases", "case_012.ply"), scans / "a.ply")
    p = run_cli("batch", "--template", str(blend), "--scans", str(scans), "--out", str(tmp_path / "o"),
                "--iterations", "3", cwd=tmp_path)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    assert (tmp_path / "o" / "a.landmarks.json").is_file()


def test_batch_bad_template_is_a_clear_error(tmp_path):
    p = run_cli("batch", "--template", str(tmp_path / "nope.ply"), "--scans", str(tmp_path),
                "--out", str(tmp_path / "o"), cwd=tmp_path)
    assert p.returncode == 2 and "template not found" in p.stderr and "Traceback" not in p.stderr


def test_batch_with_two_templates_keeps_the_better_fit(tmp_path, standard_dir):
    src = os.path.join(standard_dir, "source")
    scans = tmp_path / "scans"
    scans.mkdir()
    shutil.copy(os.path.join(standard_dir, "cases", "case_013.ply"), scans / "s.ply")
    lm = os.path.join(src, "template_landmarks.json")
    p = run_cli("batch", "--template", os.path.join(src, "template_2k.ply"), "--landmarks", lm,
                "--template", os.path.join(src, "template_5k.ply"), "--landmarks", lm,
                "--scans", str(scans), "--out", str(tmp_path / "o"), "--iterations", "3", cwd=tmp_path)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    row = list(csv.DictReader(open(tmp_path / "o" / "summary.csv")))[0]
    assert row["template"] in ("template_2k", "template_5k") and float(row["heel_spread"]) >= 0
    assert row["combine"] == "best"
    # --combine median: with two templates the median is their midpoint, so it moves each
    # landmark off the best fit's by exactly that landmark's spread
    p = run_cli("batch", "--template", os.path.join(src, "template_2k.ply"), "--landmarks", lm,
                "--template", os.path.join(src, "template_5k.ply"), "--landmarks", lm, "--combine",
                "median", "--scans", str(scans), "--out", str(tmp_path / "om"), "--iterations", "3",
                cwd=tmp_path)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    med = list(csv.DictReader(open(tmp_path / "om" / "summary.csv")))[0]
    assert med["combine"] == "median"
    for n in ("heel", "big_toe_tip", "arch2"):
        moved = np.linalg.norm([float(med[f"{n}_{a}"]) - float(row[f"{n}_{a}"]) for a in "xyz"])
        assert moved == pytest.approx(float(row[f"{n}_spread"]), abs=1e-6)
    p = run_cli("batch", "--template", os.path.join(src, "template_2k.ply"), "--template",
                os.path.join(src, "template_5k.ply"), "--landmarks", lm, "--scans", str(scans),
                "--out", str(tmp_path / "o2"), cwd=tmp_path)
    assert p.returncode == 2 and "one --landmarks" in p.stderr


def test_demo_runs_on_the_shared_sample_data(tmp_path):
    """The README's main job: two real scans and three footbench cases into one .blend."""
    p = run_cli("demo", "--out", str(tmp_path / "demo"), "--iterations", "2", cwd=tmp_path)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    out = tmp_path / "demo"
    assert (out / "demo.blend").is_file()
    for name in ("dupontgu_left_foot", "dupontgu_right_foot", "case_000", "case_001", "case_002"):
        lm = json.load(open(out / f"{name}.landmarks.json"))["landmarks"]
        assert len(lm) == 12
    assert "side left" in p.stdout and "side right" in p.stdout
    mean = float(p.stdout.split("mean landmark error over 3 footbench cases:")[1].split()[0])
    assert mean < 8.0


def test_batch_lists_the_scans_and_not_hidden_files_or_folders(tmp_path):
    from footlandmarks.batch import BatchError, list_scans
    for name in ("b.STL", "a.ply", "c.obj", "._a.ply", ".hidden.stl", "notes.txt"):
        (tmp_path / name).write_bytes(b"x")
    (tmp_path / "more.ply").mkdir()
    assert [os.path.basename(p) for p in list_scans(str(tmp_path))] == ["a.ply", "b.STL", "c.obj"]
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "._scan.stl").write_bytes(b"x")
    with pytest.raises(BatchError, match="no PLY, OBJ, STL or XYZ"):
        list_scans(str(empty))
