"""A designer's session in a Blender *with a window*, driven by timers (run by
test_panel_in_window.py under a virtual X display; not a pytest module):

    blender --enable-event-simulate --python tests/blender/ui_session.py -- TEMPLATE.ply LANDMARKS.json SCAN.ply OUT_DIR SCAN2.ply

It uses the installed extension (the caller installed the zip into this Blender's
user folder) the way a user does: File > Import of a template and a scan, the
panel's Import of the landmarks, the sidebar's Foot tab, Predict Landmarks invoked
from the sidebar, Adjust Last Operation clicked open and used, a landmark selected,
Ctrl+Z and Ctrl+Shift+Z, Predict again, Export through the file browser. Headless runs cannot see any of this: no
panel is drawn there, no undo step is pushed, and a wrong property name in draw()
only prints an error in the sidebar. Writes OUT_DIR/report.json (what was drawn,
made, undone) and, where xwd and pnmtopng exist, screenshots; exits 0 when every
step ran, 1 otherwise (the caller checks the report and the log).

Writing steps: STEPS runs one step per timer call; a step returns the seconds to wait
(panels animate: ~1 s before a screenshot). A step that must wait for something (a
running prediction) puts itself back at the front of STEPS and is marked `.quiet = True`,
so no full redraw is forced between its polls (with software GL one takes the CPU the
prediction runs on). A file load drops the timer: see step_new_file.
"""
import json
import os
import shutil
import subprocess
import sys
import traceback

import faulthandler

import bpy

faulthandler.enable()     # a crash in the window prints where the Python side was

ARGS = sys.argv[sys.argv.index("--") + 1:]
TEMPLATE, LANDMARKS, SCAN, OUT, SCAN2 = ARGS[:5]
MOD = next((m for m in bpy.context.preferences.addons.keys() if m.endswith(".footlandmarks")), None)
report = {"addon": MOD, "steps": [], "draws": {}, "shots": [], "draws_while_running": {},
          "progress_shown": []}


def finish(code):
    with open(os.path.join(OUT, "report.json"), "w") as f:
        json.dump(report, f, indent=1)
    sys.stdout.flush()
    sys.stderr.flush()
    shutil.rmtree(bpy.app.tempdir, ignore_errors=True)     # as Blender's own exit would
    os._exit(code)      # quit_blender would ask nothing, but would also exit 0 after a failure


def count_draws():
    """Count each of our panels' draw() calls made by the window (Blender looks draw up on the
    class at every redraw, so wrapping it here sees the real ones)."""
    def counted(original, name):
        # exactly (self, context): Blender sizes the call by the function's argument count,
        # so a wrapper with extra defaulted arguments crashes it
        def draw(self, context):
            report["draws"][name] = report["draws"].get(name, 0) + 1
            if running():
                report["draws_while_running"][name] = report["draws_while_running"].get(name, 0) + 1
            original(self, context)
        return draw

    ops = sys.modules[MOD + ".operators"]
    for cls in (*sys.modules[MOD + ".panel"].classes, ops.FOOTLM_OT_predict):
        cls.draw = counted(cls.draw, cls.__name__)
    shown = ops.FOOTLM_OT_predict._show_progress

    def show_progress(self, context):      # what the status bar is told while Predict runs
        job = self._job
        report["progress_shown"].append([job.fraction, job.stage, ops.running_job()[1]])
        shown(self, context)
    ops.FOOTLM_OT_predict._show_progress = show_progress


def running():
    """Whether a prediction runs in the window (the modal Predict, on its worker thread)."""
    return sys.modules[MOD + ".operators"].running_job()[0] is not None


def view3d():
    win = bpy.context.window_manager.windows[0]
    area = next(a for a in win.screen.areas if a.type == 'VIEW_3D')
    region = next(r for r in area.regions if r.type == 'UI')
    return win, area, region


def main_region(area):
    return next(r for r in area.regions if r.type == 'WINDOW')


def redraw():
    win, area, _ = view3d()
    with bpy.context.temp_override(window=win, area=area):
        bpy.ops.wm.redraw_timer(type='DRAW_WIN_SWAP', iterations=1)


def collection_names():
    return sorted(c.name for c in bpy.data.collections)


def fit_iterations():
    """footlandmarks_iterations of every fitted copy in the file."""
    return [o.get("footlandmarks_iterations") for o in bpy.data.objects if o.get("footlandmarks_target")]


def fit_seconds():
    """{scan: footlandmarks_seconds of its fitted copy}: a new run's copy, even under the old
    one's name (Replace Previous), has its own."""
    return {o["footlandmarks_target"]: o.get("footlandmarks_seconds") for o in bpy.data.objects
            if o.get("footlandmarks_target")}


def press_predict(**props):
    """What the panel's button does: the operator invoked from the sidebar region, with an
    undo step (True: a button pushes one, a script's call does not by default)."""
    win, area, region = view3d()
    with bpy.context.temp_override(window=win, area=area, region=region):
        return sorted(bpy.ops.footlandmarks.predict('INVOKE_DEFAULT', True, **props))


def landmarks_made(scan_name):
    """{landmark id: position} of the predicted Empties on a scan."""
    return {e["landmark_id"]: list(e.matrix_world.translation) for e in bpy.data.objects[scan_name].children
            if "distance_to_scan" in e.keys()}


def press(type, x, y, **mods):
    """A press and release as the user makes them, the mouse at window position (x, y)
    (Blender runs with --enable-event-simulate, so only these events arrive)."""
    win = view3d()[0]
    win.event_simulate(type='MOUSEMOVE', value='NOTHING', x=x, y=y)
    win.event_simulate(type=type, value='PRESS', x=x, y=y, **mods)     # a click needs its
    win.event_simulate(type=type, value='RELEASE', x=x, y=y, **mods)   # position on each event


def key(type, **mods):
    """A key pressed with the mouse over the 3D view."""
    r = main_region(view3d()[1])
    press(type, r.x + r.width // 2, r.y + r.height // 2, **mods)


def shot(name):
    """The X screen as a PNG (Blender's own screenshot reads a front buffer that the
    software GL under Xvfb leaves black)."""
    if not (shutil.which("xwd") and shutil.which("xwdtopnm") and shutil.which("pnmtopng")):
        return
    path = os.path.join(OUT, name)
    subprocess.run(f"xwd -root -silent | xwdtopnm 2>/dev/null | pnmtopng > '{path}'", shell=True)
    report["shots"].append(name)


def step_import():
    count_draws()
    win, area, _ = view3d()
    # each call with an undo step (True), as the menus and buttons push them
    with bpy.context.temp_override(window=win, area=area):
        bpy.ops.object.select_all(action='SELECT')
        bpy.ops.object.delete('EXEC_DEFAULT', True)  # the startup cube, camera and light
        bpy.ops.wm.ply_import('EXEC_DEFAULT', True, filepath=TEMPLATE)
        tmpl = bpy.context.selected_objects[0]       # named after the file, as for a user
        bpy.context.view_layer.objects.active = tmpl
        assert bpy.ops.footlandmarks.import_landmarks('EXEC_DEFAULT', True, filepath=LANDMARKS) == {'FINISHED'}
        bpy.ops.wm.ply_import('EXEC_DEFAULT', True, filepath=SCAN)
        scan = bpy.context.selected_objects[0]
    with bpy.context.temp_override(window=win, area=area, region=main_region(area)):
        bpy.ops.view3d.view_all()                    # Home: frame both
    area.spaces.active.show_region_ui = True         # View > Sidebar (N)
    report["template"], report["scan"] = tmpl.name, scan.name
    report["template_empties"] = sum("landmark_id" in e.keys() for e in tmpl.children)
    report["template_empty_names"] = [e.name for e in tmpl.children]
    report["scan_vertices_before"] = len(scan.data.vertices)


def step_open_foot_tab():
    _, _, region = view3d()
    region.active_panel_category = "Foot"             # the sidebar's Foot tab
    report["category"] = region.active_panel_category


def step_pick_objects():
    s = bpy.context.scene.footlandmarks                # what the two pickers set
    s.template, s.target = bpy.data.objects[report["template"]], bpy.data.objects[report["scan"]]
    bpy.context.view_layer.objects.active = s.target
    win, area, _ = view3d()
    with bpy.context.temp_override(window=win, area=area):
        # a picker changed in the UI pushes an undo step; without it, the undo Adjust Last
        # Operation makes before its re-run went back to empty pickers
        bpy.ops.ed.undo_push(message="Pick template and scan")
    report["draws_before_predict"] = dict(report["draws"])
    return 1.5          # seconds: the sidebar's panels slide into place before the screenshot


def step_before_predict_shot():
    shot("1_panel.png")


def step_predict():
    """The button: the prediction starts on a worker thread and the window stays live."""
    report["predict"] = press_predict()
    report["running_after_press"] = running()
    return 0.25


def step_while_predicting_shot():
    if running():
        shot("2a_predicting.png")


def wait_until(name, done, every=0.2, limit=60.0):
    """A step that comes back every `every` seconds until done() (at most `limit` seconds;
    done() may raise to give up sooner)."""
    def step():
        waited = report.setdefault("waited", {})
        waited[name] = waited.get(name, 0.0) + every
        if not done():
            if waited[name] > limit:
                raise RuntimeError(f"{name}: not done in {limit:.0f} s")
            STEPS.insert(0, step)
            return every
    step.__name__ = f"wait_for_{name}"
    step.quiet = True      # no forced redraw: with software GL one takes the CPU the fit runs on
    return step


def wait_for_prediction(name):
    """Until the running prediction is in."""
    return wait_until(name, lambda: not running())


def step_after_predict():
    scan = bpy.data.objects[report["scan"]]
    report["scan_empties"] = {e["landmark_id"]: list(e.matrix_world.translation)
                              for e in scan.children if "landmark_id" in e.keys()}
    report["collections_after_predict"] = collection_names()
    report["draws_at_predict"] = dict(report["draws"])
    report["fit_iterations_at_predict"] = fit_iterations()
    return 1.5


def step_settle():
    """Let the sidebar's panels slide to their new sizes (an animation the window's own timer
    events drive, so it needs redraws spread over time) before a screenshot."""
    view3d()[1].tag_redraw()
    return 0.4


def step_after_predict_shot():
    report["draws_after_predict"] = dict(report["draws"])
    shot("2_after_predict.png")


def step_undo_select():
    key('Z', ctrl=True)                          # Ctrl+Z: the landmark's selection (an undo step, as in Blender)


def step_undo():
    report["collections_after_undo_select"] = collection_names()
    key('Z', ctrl=True)                          # Ctrl+Z: the prediction


def step_after_undo():
    report["collections_after_undo"] = collection_names()
    report["objects_after_undo"] = sorted(o.name for o in bpy.data.objects)
    report["scan_vertices_after_undo"] = len(bpy.data.objects[report["scan"]].data.vertices)
    key('Z', ctrl=True, shift=True)              # Ctrl+Shift+Z: redo


def step_after_redo():
    report["collections_after_redo"] = collection_names()


def step_cancel_predict():
    """Predict pressed, then Esc before it is in: nothing may change."""
    report["collections_before_cancel"] = collection_names()
    report["objects_before_cancel"] = sorted(o.name for o in bpy.data.objects)
    report["fit_seconds_before_cancel"] = fit_seconds()
    report["cancel_press"] = press_predict()
    key('ESC')
    return 0.5


def step_after_cancel():
    report["running_after_cancel"] = running()
    report["collections_after_cancel"] = collection_names()
    report["objects_after_cancel"] = sorted(o.name for o in bpy.data.objects)
    return 2.0        # longer than the cancelled run would have taken: nothing may arrive late


def step_after_cancel_settled():
    report["collections_after_cancel_settled"] = collection_names()
    report["fit_seconds_after_cancel_settled"] = fit_seconds()


def step_predict_again():
    """Predict pressed a second time: the new prediction replaces the first (Replace Previous)."""
    report["predict_again"] = press_predict()


def step_after_predict_again():
    report["collections_after_predict_again"] = collection_names()
    s = bpy.context.scene.footlandmarks
    report["pickers_at_the_end"] = [getattr(s.template, "name", None), getattr(s.target, "name", None)]
    report["scan_children_after_predict_again"] = len(bpy.data.objects[report["scan"]].children)
    report["scan_children_after_predict_again"] = len(bpy.data.objects[report["scan"]].children)


def step_select_landmark():
    """A click on a predicted landmark: the sub-panels keep showing its scan's."""
    scan = bpy.data.objects[report["scan"]]
    heel = next(e for e in scan.children if e.get("landmark_id") == "heel")
    win, area, region = view3d()
    with bpy.context.temp_override(window=win, area=area, region=region):
        # what a click on "heel" in the Landmarks sub-panel runs
        report["select_landmark"] = sorted(bpy.ops.footlandmarks.select_landmark(
            'INVOKE_DEFAULT', True, empty=heel.name))
    report["active_after_select"] = bpy.context.view_layer.objects.active.name
    report["draws_before_select"] = dict(report["draws"])
    return 1.0


def step_landmark_shot():
    report["draws_after_select"] = dict(report["draws"])
    shot("4_landmark_selected.png")
    scan = bpy.data.objects[report["scan"]]
    bpy.context.view_layer.objects.active = scan      # back, for the steps after


def step_open_adjust_panel():
    """Click the collapsed Adjust Last Operation panel (bottom left of the 3D view) open."""
    hud = next((r for r in view3d()[1].regions if r.type == 'HUD'), None)
    report["hud"] = hud is not None and hud.width > 1
    if report["hud"]:
        press('LEFTMOUSE', hud.x + min(60, hud.width // 2), hud.y + hud.height // 2)
    return 1.0


def step_adjust_panel_shot():
    report["draws_adjust_panel"] = report["draws"].get("FOOTLM_OT_predict", 0)
    shot("3_adjust_last_operation.png")


def step_adjust_last_operation():
    """The Adjust Last Operation panel: change a setting of the last Predict (here: 3
    iterations); Blender undoes it and runs it again with the new value."""
    op = bpy.context.window_manager.operators[-1]
    report["last_operator"] = op.bl_idname
    op.properties.customize, op.properties.iterations = True, 3
    win, area, _ = view3d()
    with bpy.context.temp_override(window=win, area=area, region=main_region(area)):
        # True: as from the panel, the re-run pushes its undo step (a script's call would not)
        report["undo_redo"] = sorted(bpy.ops.ed.undo_redo('EXEC_DEFAULT', True))
    report["collections_after_adjust"] = collection_names()
    report["fit_iterations_after_adjust"] = fit_iterations()


def step_export_with_the_file_browser():
    """The panel's Export: a file browser opens (a second window); the user types a name
    and presses Export."""
    scan = bpy.data.objects[report["scan"]]
    bpy.context.view_layer.objects.active = scan
    win, area, region = view3d()
    with bpy.context.temp_override(window=win, area=area, region=region):
        report["export_invoke"] = sorted(bpy.ops.footlandmarks.export_landmarks('INVOKE_DEFAULT'))
    return 1.0


def _file_browser():
    wm = bpy.context.window_manager
    return [(w, a) for w in wm.windows for a in w.screen.areas if a.type == 'FILE_BROWSER']


def step_export_fill_in():
    browser = _file_browser()
    report["file_browser_opened"] = bool(browser)
    if browser:
        params = browser[0][1].spaces.active.params
        report["file_browser_filter"] = params.filter_glob
        params.directory = OUT.encode()
        params.filename = "exported_landmarks.json"
    # a new directory is listed by a background job: executing while it runs crashed Blender
    # 4.3.2 once (segfault in file.execute, on a loaded 2-core CI run), so give it time
    return 1.5


def step_export_confirm():
    browser = _file_browser()
    if browser:
        w, a = browser[0]
        r = next(r for r in a.regions if r.type == 'WINDOW')
        with bpy.context.temp_override(window=w, area=a, region=r):
            report["export_execute"] = sorted(bpy.ops.file.execute())
    return 1.0


def step_after_export():
    path = os.path.join(OUT, "exported_landmarks.json")
    report["exported"] = json.load(open(path)) if os.path.exists(path) else None
    report["windows_after_export"] = len(bpy.context.window_manager.windows)


def step_add_landmark_at_cursor():
    """Annotating: the template active, the 3D cursor just off its surface, a name typed in
    the Landmarks sub-panel, Add at Cursor pressed (from the sidebar, with its undo step)."""
    tmpl = bpy.data.objects[report["template"]]
    bpy.context.view_layer.objects.active = tmpl
    v = tmpl.matrix_world @ tmpl.data.vertices[0].co
    n = (tmpl.matrix_world.to_3x3() @ tmpl.data.vertices[0].normal).normalized()
    bpy.context.scene.cursor.location = v + 0.004 * n          # 4 mm off the surface
    s = bpy.context.scene.footlandmarks
    s.landmark_name = "my_point"
    win, area, region = view3d()
    with bpy.context.temp_override(window=win, area=area, region=region):
        report["add_landmark"] = sorted(bpy.ops.footlandmarks.add_landmark(
            'INVOKE_DEFAULT', True, name=s.landmark_name))
    e = next((c for c in tmpl.children if c.get("landmark_id") == "my_point"), None)
    report["added_landmark_off_vertex_mm"] = None if e is None else (e.matrix_world.translation - v).length * 1000
    report["template_empties_after_add"] = sum("landmark_id" in c.keys() for c in tmpl.children)
    return 1.0


def step_add_landmark_shot():
    shot("5_landmark_added.png")


def step_import_second_scan():
    """A second scan; both scans and the template selected (the template last), as a user
    does before Predict on 2 Selected Scans."""
    win, area, _ = view3d()
    with bpy.context.temp_override(window=win, area=area):
        bpy.ops.wm.ply_import('EXEC_DEFAULT', True, filepath=SCAN2)
    report["scan2"] = bpy.context.selected_objects[0].name
    report["fit_seconds_before_selected"] = fit_seconds()
    names = (report["template"], report["scan"], report["scan2"])
    for o in bpy.context.view_layer.objects:
        o.select_set(o.name in names)
    bpy.context.view_layer.objects.active = bpy.data.objects[report["template"]]
    with bpy.context.temp_override(window=win, area=area):
        bpy.ops.ed.undo_push(message="Select")
    report["draws_before_selected"] = dict(report["draws"])
    return 1.0


def step_predict_selected():
    report["predict_selected"] = press_predict(selected_scans=True)


def step_after_predict_selected():
    report["labels_seen"] = sorted({p[2] for p in report["progress_shown"] if p[2]})
    report["selected_landmarks"] = {n: landmarks_made(n) for n in (report["scan"], report["scan2"])}
    report["fit_seconds_after_selected"] = fit_seconds()


def step_undo_selected():
    key('Z', ctrl=True)                          # one Ctrl+Z: the whole run


def step_after_undo_selected():
    report["fit_seconds_after_undo_selected"] = fit_seconds()
    report["scan2_children_after_undo_selected"] = len(bpy.data.objects[report["scan2"]].children)
    key('Z', ctrl=True, shift=True)


def step_after_redo_selected():
    report["fit_seconds_after_redo_selected"] = fit_seconds()


def step_predict_selected_then_esc():
    """Predict on both again, and Esc once the second scan has started: the first scan's new
    landmarks stay, the second keeps its earlier ones."""
    report["predict_selected_again"] = press_predict(selected_scans=True)


def second_scan_started():
    label = sys.modules[MOD + ".operators"].running_job()[1]
    if label != "scan 2 of 2" and not running():
        raise RuntimeError(f"the second scan never started (label {label!r})")
    return label == "scan 2 of 2"


def step_esc_on_the_second_scan():
    key('ESC')
    return 2.0


def step_after_esc_on_the_second_scan():
    report["running_after_second_esc"] = running()
    report["fit_seconds_after_second_esc"] = fit_seconds()
    report["landmarks_after_second_esc"] = {n: landmarks_made(n) for n in (report["scan"], report["scan2"])}


def press_calibrate():
    """The panel's Calibrate Template button, invoked from the sidebar region."""
    win, area, region = view3d()
    with bpy.context.temp_override(window=win, area=area, region=region):
        return sorted(bpy.ops.footlandmarks.calibrate_template('INVOKE_DEFAULT', True))


def calibrated_objects():
    col = bpy.data.collections.get(f"Calibrated {report['template']}")
    return None if col is None else sorted(o.name for o in col.objects)


def step_calibrate():
    """Calibrate Template on the two scans (their predictions as they are) from the button: on
    the worker thread, the window live; the panel offers it for the two selected scans."""
    names = (report["template"], report["scan"], report["scan2"])
    for o in bpy.context.view_layer.objects:
        o.select_set(o.name in names)
    bpy.context.view_layer.objects.active = bpy.data.objects[report["template"]]
    report["draws_before_calibrate"] = dict(report["draws"])
    report["calibrate"] = press_calibrate()
    report["calibrate_running_after_press"] = running()
    report["calibrate_label"] = sys.modules[MOD + ".operators"].running_job()[1]
    return 0.25


def step_after_calibrate():
    report["calibrated"] = calibrated_objects()
    report["draws_after_calibrate"] = dict(report["draws"])


def step_calibrate_then_esc():
    report["calibrate_again"] = press_calibrate()
    report["calibrate_again_running"] = running()
    return 0.3


def step_esc_calibration():
    key('ESC')
    return 2.0


def step_after_esc_calibration():
    report["running_after_calibrate_esc"] = running()
    report["calibrated_collections_after_esc"] = sorted(
        c.name for c in bpy.data.collections if c.name.startswith("Calibrated "))


def step_open_another_file_while_predicting():
    """File > New while a prediction runs: Blender ends the operator itself (its cancel());
    nothing may be left running or arrive in the new file."""
    report["predict_before_new_file"] = press_predict(selected_scans=True)
    return 0.3


def step_new_file():
    report["running_before_new_file"] = running()
    @bpy.app.handlers.persistent
    def go_on(*_):
        # a file load drops the session's timer (a persistent timer instead crashed Blender
        # 4.3 in the file browser's execute): start it again in the new file
        bpy.app.timers.register(run_next, first_interval=3.0)
    bpy.app.handlers.load_post.append(go_on)
    win = view3d()[0]
    with bpy.context.temp_override(window=win):
        report["read_homefile"] = sorted(bpy.ops.wm.read_homefile('EXEC_DEFAULT', use_empty=True))
    return 3.0


def step_after_new_file():
    report["running_after_new_file"] = running()
    report["objects_after_new_file"] = sorted(o.name for o in bpy.data.objects)


STEPS = [step_import, step_open_foot_tab, step_pick_objects, step_before_predict_shot, step_predict,
         step_while_predicting_shot, wait_for_prediction("predict"), step_after_predict,
         step_settle, step_settle, step_settle, step_after_predict_shot, step_open_adjust_panel, step_settle,
         step_adjust_panel_shot, step_adjust_last_operation, step_select_landmark,
         step_landmark_shot,
         step_undo_select, step_undo, step_after_undo, step_after_redo,
         step_cancel_predict, step_after_cancel, step_after_cancel_settled,
         step_predict_again, wait_for_prediction("predict_again"), step_after_predict_again,
         step_export_with_the_file_browser, step_export_fill_in, step_export_confirm, step_after_export,
         step_add_landmark_at_cursor, step_add_landmark_shot,
         step_import_second_scan, step_predict_selected, wait_for_prediction("selected"),
         step_after_predict_selected, step_undo_selected, step_after_undo_selected,
         step_after_redo_selected, step_predict_selected_then_esc,
         wait_until("second_scan", second_scan_started, every=0.05), step_esc_on_the_second_scan,
         step_after_esc_on_the_second_scan,
         step_calibrate, wait_until("calibrate", lambda: not running()), step_after_calibrate,
         step_calibrate_then_esc, step_esc_calibration, step_after_esc_calibration,
         step_open_another_file_while_predicting, step_new_file, step_after_new_file]


def run_next():
    """One step per timer call, with the window redrawn in between (as a user's clicks are)."""
    try:
        if not STEPS:
            report["ok"] = True
            finish(0)
        step = STEPS.pop(0)
        delay = step() or 0.3
        if not getattr(step, "quiet", False):
            redraw()
        report["steps"].append(step.__name__)
    except Exception:
        report["error"] = traceback.format_exc()
        print(report["error"], file=sys.stderr)
        finish(1)
    return delay


os.makedirs(OUT, exist_ok=True)
if MOD is None:
    report["error"] = "the footlandmarks extension is not enabled in this Blender"
    finish(1)
bpy.context.preferences.view.show_splash = False     # read before the splash would open
bpy.app.timers.register(run_next, first_interval=1.0)
