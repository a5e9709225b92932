"""The sidebar panel in a Blender with a window: what headless runs never draw.

The zip is installed with the README's `blender --command extension install-file`
line into a fresh user folder, then a Blender with a window (a virtual X display,
software GL) runs tests/blender/ui_session.py: the user's clicks as timer steps.
Needs a Blender binary and xvfb-run, so it runs inside `.ci/py313-blenders` (Debian's
Blender 4.3.2) and is skipped under the bpy module. FOOTLM_UI_SHOTS=DIR keeps the
screenshots (xwd) for a person to look at.
"""
import json
import os
import shutil
import signal
import subprocess
import sys

import numpy as np
import pytest

from tests.blender.conftest import NAMES, REPO, blender_binary, clean_user_env, readme_install

pytestmark = [
    pytest.mark.skipif(not sys.platform.startswith("linux"), reason="installs the linux-x64 zip"),
    pytest.mark.skipif(not blender_binary(), reason="needs a Blender binary with a window "
                       "(runs under .ci/py313-blenders)"),
    pytest.mark.skipif(shutil.which("xvfb-run") is None, reason="needs xvfb-run (a virtual X display)"),
]

# what Blender prints where a panel's draw() or an operator fails in the UI
UI_ERRORS = ("Traceback", "property not found", "Error: Python", "rna_uiItem", "unknown operator")


@pytest.fixture(scope="module")
def session(linux_zip, standard_dir, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ui")
    env = clean_user_env(tmp / "user")
    p = readme_install(linux_zip, env)
    assert p.returncode == 0, p.stdout + p.stderr
    out = os.environ.get("FOOTLM_UI_SHOTS") or str(tmp / "out")
    src = os.path.join(standard_dir, "source")
    case = os.path.join(standard_dir, "cases", "case_004")          # a mesh case
    case2 = os.path.join(standard_dir, "cases", "case_011")         # and another, for Selected Scans
    # its own process group: a session that hangs is killed whole (xvfb-run, Xvfb and
    # Blender), not left spinning behind the test run
    p = subprocess.Popen(["xvfb-run", "-a", "-s", "-screen 0 1600x1400x24", blender_binary(),
                          "--enable-event-simulate",     # the session's key presses are the only input
                          "--python", os.path.join(REPO, "tests", "blender", "ui_session.py"),
                          "--", os.path.join(src, "template_2k.ply"), os.path.join(src, "template_landmarks.json"),
                          case + ".ply", out, case2 + ".ply"], stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True, env=env, cwd=str(tmp), start_new_session=True)
    try:
        log, _ = p.communicate(timeout=300)          # about a minute when it works
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        log, _ = p.communicate()
        pytest.fail(f"the window session hung (killed after 300 s):\n{log[-4000:]}")
    report_path = os.path.join(out, "report.json")
    assert os.path.exists(report_path), f"exit {p.returncode}, no report:\n{log[-4000:]}"
    with open(report_path) as f:
        report = json.load(f)
    with open(case + ".json") as f:
        truth = json.load(f)["landmarks"]
    with open(case2 + ".json") as f:
        report["truth2"] = json.load(f)["landmarks"]
    return p.returncode, report, log, truth


def test_the_users_session_runs_and_nothing_fails_in_the_ui(session):
    code, report, log, _ = session
    assert code == 0 and report.get("ok"), report.get("error", "") + log[-4000:]
    assert report["addon"] == "bl_ext.user_default.footlandmarks"     # the installed zip, not a checkout
    bad = [ln for ln in log.splitlines() if any(e in ln for e in UI_ERRORS)]
    assert not bad, "\n".join(bad)


def test_the_foot_tab_draws_every_panel(session):
    _, report, _, _ = session
    assert report["category"] == "Foot"
    before, after = report["draws_before_predict"], report["draws_after_predict"]
    # the main panel and its two sub-panels were drawn by the window before any prediction
    for name in ("FOOTLM_PT_main", "FOOTLM_PT_landmarks", "FOOTLM_PT_measurements"):
        assert before.get(name, 0) >= 1, before
        assert after[name] > before[name], (name, before, after)       # redrawn with the result


def test_predict_from_the_sidebar_puts_landmarks_on_the_scan(session):
    _, report, _, truth = session
    assert report["template_empties"] == 12                              # the panel's Import
    # the button starts it on a worker thread; the landmarks arrive when it ends
    assert report["predict"] == ["RUNNING_MODAL"] and report["running_after_press"]
    got = report["scan_empties"]
    assert sorted(got) == sorted(NAMES)
    err_mm = np.mean([np.linalg.norm(np.subtract(got[n], truth[n])) for n in NAMES]) * 1000
    assert err_mm < 8.0, err_mm                                          # footbench: ~3 mm
    assert f"Landmarks {report['scan']}" in report["collections_after_predict"]


def test_the_window_stays_live_and_shows_progress_while_predict_runs(session):
    """While the registration runs, the window redraws: the panel shows the stage and a
    progress bar (drawn, not only set), the status bar the stage, rising to the end."""
    _, report, _, _ = session
    assert report["draws_while_running"].get("FOOTLM_PT_main", 0) >= 1, report["draws_while_running"]
    shown = report["progress_shown"]
    # one list per run (the fraction starts again); within a run it only rises
    starts = [0] + [i for i in range(1, len(shown)) if shown[i][0] < shown[i - 1][0]] + [len(shown)]
    runs = [shown[a:b] for a, b in zip(starts, starts[1:])]
    assert all([p[0] for p in run] == sorted(p[0] for p in run) for run in runs), runs
    # the first run's draws come sparsely (software GL compiles its shaders then: 2-4 draws
    # over ~2 s on the 2-core VM), the later ones at about the timer's 4 a second
    assert len(runs[0]) >= 2 and max(len(run) for run in runs) >= 4, shown
    # the stages in between show too: looked for in every run, since the first run's few draws
    # can all miss them (a CI run on f66a6e6 drew "checking the scan", "deformation graph" and
    # "landmarks" only; its rigid stage and fit took 0.15-0.5 s each)
    assert any({"rigid alignment", "non-rigid fit"} & {p[1] for p in run} for run in runs), runs


def test_esc_cancels_a_running_prediction_and_changes_nothing(session):
    _, report, _, _ = session
    assert report["cancel_press"] == ["RUNNING_MODAL"]
    assert not report["running_after_cancel"]
    assert report["collections_after_cancel"] == report["collections_before_cancel"]
    assert report["objects_after_cancel"] == report["objects_before_cancel"]
    # and nothing arrives later from the stopped worker
    assert report["collections_after_cancel_settled"] == report["collections_before_cancel"]
    assert report["fit_seconds_after_cancel_settled"] == report["fit_seconds_before_cancel"]


def test_undo_takes_the_prediction_back_and_redo_restores_it(session):
    _, report, _, _ = session
    # the first Ctrl+Z takes back the landmark's selection (its own undo step), the next the
    # prediction: back to the template, its Empties and the scan, nothing else
    assert report["collections_after_undo_select"] == report["collections_after_predict"]
    assert report["collections_after_undo"] == ["Collection"]
    assert report["objects_after_undo"] == sorted(
        [report["template"], report["scan"], *report["template_empty_names"]])
    assert report["scan_vertices_after_undo"] == report["scan_vertices_before"]
    assert report["collections_after_redo"] == report["collections_after_predict"]   # Ctrl+Shift+Z


def test_adjust_last_operation_reruns_predict_in_place(session):
    """Changing a setting in the Adjust Last Operation panel replaces the result (Blender
    undoes the run and repeats it on the same template and scan), it does not add one."""
    _, report, _, _ = session
    assert report["hud"] and report["draws_adjust_panel"] >= 1     # clicked open, our draw() ran
    assert report["last_operator"] == "FOOTLANDMARKS_OT_predict"
    assert report["undo_redo"] == ["FINISHED"]
    assert report["collections_after_adjust"] == report["collections_after_predict"]
    (before,), (after,) = report["fit_iterations_at_predict"], report["fit_iterations_after_adjust"]
    assert after < before          # 3 iterations per soft stage instead of 5: the new value ran


def test_selecting_a_landmark_redraws_its_scans_landmarks(session):
    _, report, _, _ = session
    assert report["select_landmark"] == ["FINISHED"] and report["active_after_select"].startswith("heel")
    before, after = report["draws_before_select"], report["draws_after_select"]
    assert after["FOOTLM_PT_landmarks"] > before["FOOTLM_PT_landmarks"]


def test_predict_pressed_again_replaces_the_first_prediction(session):
    _, report, _, _ = session
    assert report["predict_again"] == ["RUNNING_MODAL"]
    assert report["collections_after_predict_again"] == report["collections_after_predict"]
    assert report["scan_children_after_predict_again"] == 12
    # the pickers survived Adjust Last Operation, undo and redo
    assert report["pickers_at_the_end"] == [report["template"], report["scan"]]


def test_export_through_the_file_browser_writes_the_landmarks(session):
    """The panel's Export opens Blender's file browser (JSON and CSV shown); a name typed
    there and Export pressed writes the scan's landmarks by id, in world coordinates."""
    _, report, _, _ = session
    assert report["export_invoke"] == ["RUNNING_MODAL"] and report["file_browser_opened"]
    assert report["file_browser_filter"] == "*.json;*.csv"
    assert report["export_execute"] == ["FINISHED"] and report["windows_after_export"] == 1
    got = report["exported"]["landmarks"]
    assert sorted(got) == sorted(NAMES)
    # the same settings as the first Predict, so the same landmarks
    assert max(np.linalg.norm(np.subtract(got[n], report["scan_empties"][n])) for n in NAMES) < 1e-6


def test_add_landmark_at_cursor_annotates_the_template(session):
    """The 3D cursor 4 mm off the template's surface, a name, Add at Cursor: a 13th landmark
    Empty, snapped back onto the surface (within a fraction of a mm of the vertex the cursor
    was put beside, on a smooth 2k mesh)."""
    _, report, _, _ = session
    assert report["add_landmark"] == ["FINISHED"] and report["template_empties_after_add"] == 13
    assert report["added_landmark_off_vertex_mm"] < 1.0, report["added_landmark_off_vertex_mm"]


def _error_mm(got, truth):
    return np.mean([np.linalg.norm(np.subtract(got[n], truth[n])) for n in NAMES]) * 1000


def test_predict_on_selected_scans_runs_each_and_esc_keeps_the_ones_done(session):
    """Two scans and the template selected, Predict on 2 Selected Scans: one after the other
    ("scan 1 of 2", "scan 2 of 2" in the panel), each with its own landmarks. Pressed again
    and Esc during the second: the first scan's new prediction is kept, the second keeps its
    earlier one."""
    _, report, _, truth = session
    first, second = report["scan"], report["scan2"]
    assert report["predict_selected"] == ["RUNNING_MODAL"]
    assert report["labels_seen"] == ["scan 1 of 2", "scan 2 of 2"]
    got = report["selected_landmarks"]
    assert _error_mm(got[first], truth) < 8.0 and _error_mm(got[second], report["truth2"]) < 8.0
    # one Ctrl+Z takes the whole run back (the first scan's earlier prediction returns, the
    # second has none), Ctrl+Shift+Z brings it back
    assert report["fit_seconds_after_undo_selected"] == report["fit_seconds_before_selected"]
    assert report["scan2_children_after_undo_selected"] == 0
    assert report["fit_seconds_after_redo_selected"] == report["fit_seconds_after_selected"]
    assert report["predict_selected_again"] == ["RUNNING_MODAL"]
    assert not report["running_after_second_esc"]
    before, after = report["fit_seconds_after_selected"], report["fit_seconds_after_second_esc"]
    assert after[first] != before[first] and after[second] == before[second], (before, after)
    assert report["landmarks_after_second_esc"][second] == got[second]


def test_calibrate_template_runs_in_the_window_and_esc_stops_it(session):
    """Calibrate Template pressed with the two predicted scans selected: on the worker (the
    panel shows it, the window draws), then a calibrated copy in its own collection; pressed
    again and Esc: nothing more is made."""
    _, report, _, _ = session
    assert report["calibrate"] == ["RUNNING_MODAL"] and report["calibrate_running_after_press"]
    assert report["calibrate_label"] == "calibrating"
    made = report["calibrated"]
    template = report["template"]
    assert made is not None and f"{template}_calibrated" in made
    assert len(made) == 1 + report["template_empties_after_add"], made    # the copy and its Empties
    assert report["draws_after_calibrate"]["FOOTLM_PT_main"] > report["draws_before_calibrate"]["FOOTLM_PT_main"]
    assert report["calibrate_again"] == ["RUNNING_MODAL"] and report["calibrate_again_running"]
    assert not report["running_after_calibrate_esc"]
    assert report["calibrated_collections_after_esc"] == [f"Calibrated {template}"]


def test_a_new_file_while_predict_runs_ends_it_cleanly(session):
    _, report, _, _ = session
    assert report["predict_before_new_file"] == ["RUNNING_MODAL"] and report["running_before_new_file"]
    assert report["read_homefile"] == ["FINISHED"]
    assert not report["running_after_new_file"] and report["objects_after_new_file"] == []
