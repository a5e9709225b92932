"""Operators: predict landmarks, import and export landmark files.

Thin: gather world-space arrays from the scene, call core.predict_landmarks,
write the answer into new objects. The user's template and scan are only read;
every result goes into a new collection.
"""

import math
import os
import sys
import time

import bpy
from bpy.props import BoolProperty, CollectionProperty, EnumProperty, StringProperty
from bpy_extras.io_utils import ExportHelper, ImportHelper

from . import convert
from .background import Job
from .core import FootLandmarksError, predict_feet, predict_landmarks
from .core.geometry import faces_within
from .core.templates import Template, predict_with_templates
from .core.landmarks import read_landmarks as read_landmark_file
from .core.landmarks import write_landmarks_csv, write_landmarks_json
from .props import RegistrationOptions, copy_options, draw_options, landmark_suggestions, to_options


MEASURE_PREFIX = "measure_"


def fit_objects_for(scan) -> list:
    """The fit objects of every prediction made on scan, oldest first."""
    fits = [o for o in bpy.data.objects if o.get("footlandmarks_template") is not None
            and convert.made_for(o, scan)]
    # by their collection's making time; stable: fits without one keep their (name) order
    return sorted(fits, key=lambda f: convert.made_time(
        f.users_collection[0] if f.users_collection else None))


class UserError(Exception):
    """A problem with the scene the user can fix; reported, never a traceback."""


def _a_type(ob) -> str:
    """'a curve', 'an empty', 'a point cloud': the object's type as a message says it."""
    word = ob.type.lower().replace("_", " ").replace("pointcloud", "point cloud")
    return ("an " if word[0] in "aeiou" else "a ") + word


def resolve_objects(context, template_name: str, target_name: str):
    """(template, target) from explicit names, else the panel settings, else the selection."""
    settings = getattr(context.scene, "footlandmarks", None)

    def by_name(name, role):
        ob = bpy.data.objects.get(name)
        if ob is None:
            raise UserError(f"no object named '{name}' for the {role}")
        return ob

    if target_name:
        target = by_name(target_name, "scan")
    elif settings is not None and settings.target is not None and not template_name:
        target = settings.target
    else:
        target = context.active_object
    if template_name:
        template = by_name(template_name, "template")
    elif settings is not None and settings.template is not None:
        template = settings.template
    else:
        others = [o for o in (context.selected_objects or []) if o is not target and o.type == 'MESH']
        template = others[0] if len(others) == 1 else None
    if target is None:
        raise UserError("no scan: make the scan the active object, pick it in the Foot panel, "
                        "or pass target='name'")
    if template is None:
        raise UserError("no template: select the template and the scan (scan active), pick it in "
                        "the Foot panel, or pass template='name'")
    if template.type != 'MESH':
        raise UserError(f"the template '{template.name}' is {_a_type(template)}, not a mesh")
    if not convert.is_scan_type(target):
        raise UserError(f"the scan '{target.name}' is {_a_type(target)}, not a mesh or a point cloud")
    if template == target:
        raise UserError(f"'{template.name}' is both the template and the scan; pick two objects")
    return template, target


def _template_arrays(template, depsgraph):
    empties = convert.landmark_empties(template)
    if not empties:
        raise UserError(f"the template '{template.name}' has no landmarks: parent Empties to it "
                        "(or import a landmark file onto it)")
    twice = convert.duplicate_ids(empties)
    if twice:
        name, names = next(iter(twice.items()))
        raise UserError(f"the template '{template.name}' has {len(names)} Empties for the landmark "
                        f"'{name}' ({', '.join(names)}); keep one (the landmark_id property names "
                        "the landmark)")
    landmarks = convert.read_landmarks(template, empties)
    V, F = convert.world_mesh(template, depsgraph)
    if len(V) == 0:
        raise UserError(f"the mesh '{template.name}' is empty: it has no vertices")
    return Template(template.name, V, landmarks, F)


class Inputs:
    """What a prediction reads from the scene, as world-space arrays (taken on the main thread:
    the registration may then run on another, which must never touch bpy)."""

    def __init__(self, templates, X, FX):
        self.templates, self.X, self.FX = templates, X, FX


def gather_inputs(context, template, target, extra_templates=()) -> Inputs:
    """The template(s) and the scan as arrays; UserError for an empty mesh or a template
    without landmarks."""
    depsgraph = context.evaluated_depsgraph_get()
    templates = [_template_arrays(t, depsgraph) for t in (template, *extra_templates)]
    return Inputs(templates, *scan_arrays(target, depsgraph))


def scan_arrays(target, depsgraph):
    """A scan's world-space (points, triangles or None); UserError when it has no points."""
    X, FX = convert.world_mesh(target, depsgraph)
    if len(X) == 0 and target.type == 'MESH' and len(target.data.vertices):
        # modifiers that delete everything, or make points where this Blender cannot read them
        raise UserError(f"the mesh '{target.name}' has no vertices after its modifiers (turn them "
                        "off in the viewport; points made by Geometry Nodes are read from Blender 5)")
    if len(X) == 0:
        raise UserError(f"the point cloud '{target.name}' is empty: it has no points"
                        if target.type == 'POINTCLOUD' else
                        f"the mesh '{target.name}' is empty: it has no vertices")
    return X, FX


def compute_prediction(inputs: Inputs, options, progress=None, combine: str = "best",
                       both_feet: bool = False) -> dict:
    """The registration alone (core only, no bpy: safe on a worker thread). Returns
    {"result", "template", "spread", "fit_quality", "other_foot"}; UserError for what the
    core refuses. An exception raised by progress (a cancel) goes through unchanged."""
    templates, X, FX = inputs.templates, inputs.X, inputs.FX
    spread, quality, other_foot = None, None, None
    try:
        if len(templates) == 1:
            t = templates[0]
            kw = dict(template_faces=t.faces, target_faces=FX, options=options, progress=progress)
            if both_feet:
                feet = predict_feet(t.vertices, t.landmarks, X, **kw)
                result, other_foot = feet[0], (feet[1] if len(feet) > 1 else None)
            else:
                result = predict_landmarks(t.vertices, t.landmarks, X, **kw)
        else:
            multi = predict_with_templates(templates, X, target_faces=FX, options=options,
                                           progress=progress)
            result, spread, quality = multi.combined(combine, X, FX), multi.spread, multi.fit_quality
            t = next(tp for tp in templates if tp.name == multi.chosen)
    except FootLandmarksError as e:
        raise UserError(str(e)) from None
    return {"result": result, "template": t, "spread": spread, "fit_quality": quality,
            "other_foot": other_foot}


def write_prediction(context, target, inputs: Inputs, outcome: dict, write_other_foot: bool = False,
                     replace: bool = False) -> dict:
    """Write compute_prediction's outcome on the scan `target` (main thread). Returns what was
    made; see run_prediction."""
    t, result, other_foot = outcome["template"], outcome["result"], outcome["other_foot"]
    X, FX = inputs.X, inputs.FX
    removed = remove_predictions(target, context.scene) if replace else 0
    made = _write_result(target, t, X, FX, result, f"Landmarks {target.name}", outcome["spread"],
                         outcome["fit_quality"])
    made.update(result=result, spread=outcome["spread"], fit_quality=outcome["fit_quality"],
                template=t.name, other_foot=other_foot, other_foot_made=None, removed=removed)
    if other_foot is not None and write_other_foot:    # the same arrays, no second conversion
        made["other_foot_made"] = _write_result(target, t, X, FX, other_foot,
                                                f"Landmarks {target.name} (other foot)", None, None)
    return made


def run_prediction(context, template, target, options, progress=None, extra_templates=(),
                   combine: str = "best", both_feet: bool = False, result=None,
                   write_other_foot: bool = False, replace: bool = False) -> dict:
    """Register template (and any extra templates) onto target and write the results.

    With extra templates every one is registered, the best fit is written, and
    each landmark Empty gets the spread of the templates' predictions as its
    confidence figure. Returns what was made. Raises UserError for a scene the
    registration cannot use. both_feet (one template): a scan holding two feet also gives
    the other foot's Result as made["other_foot"] (core.predict_feet: one pass), written too
    with write_other_foot (in "Landmarks <scan> (other foot)", what was made as
    made["other_foot_made"]); result: write this Result (such an other foot's, on the same
    scan) instead of registering. replace: the scan's earlier predictions are removed
    (remove_predictions) once this one has succeeded, before it is written.
    """
    inputs = gather_inputs(context, template, target, extra_templates)
    if result is not None:
        outcome = {"result": result, "template": inputs.templates[0], "spread": None,
                   "fit_quality": None, "other_foot": None}
    else:
        outcome = compute_prediction(inputs, options, progress, combine, both_feet)
    return write_prediction(context, target, inputs, outcome, write_other_foot, replace)


def _is_ours(ob, target) -> bool:
    """Objects a prediction on target made: its landmark Empties (they carry distance_to_scan;
    a user's own annotations on the scan do not), fitted copies, left-out points."""
    if ob.type == 'EMPTY':
        return ob.parent == target and "distance_to_scan" in ob.keys()
    return made_by_a_prediction(ob)


def remove_predictions(target, scene) -> int:
    """Delete the earlier predictions on target: the collections made for it and what the
    predictions put there. Anything else found in such a collection is kept (moved to
    scene's own collection if it is in no other). Returns the number of collections removed."""
    cols = [c for c in bpy.data.collections if convert.made_for(c, target)]
    for col in cols:
        for ob in list(col.objects):
            if _is_ours(ob, target):
                data = ob.data
                bpy.data.objects.remove(ob)
                if isinstance(data, bpy.types.Mesh) and data.users == 0:
                    bpy.data.meshes.remove(data)
            else:
                if len(ob.users_collection) == 1:
                    scene.collection.objects.link(ob)
                col.objects.unlink(ob)
        bpy.data.collections.remove(col)
    return len(cols)


def _write_result(target, t, X, FX, result, collection_name, spread, quality) -> dict:
    """The objects of one Result on the scan `target` (X, FX: its world-space arrays; t: the
    template's): landmark Empties, the shape-keyed fit, what was left out, in a new collection."""
    col = convert.new_collection(collection_name)
    extra = {"distance_to_scan": result.landmark_distance,
             "in_scan": {n: int(v) for n, v in result.landmark_in_scan.items()},
             "distortion": {n: v for n, v in result.landmark_distortion.items() if math.isfinite(v)},
             "distorted": {n: int(v) for n, v in result.landmark_distorted.items()}}
    if spread is not None:
        extra["spread"] = spread
    empties = convert.add_landmark_empties(target, result.landmarks, col, extra=extra)
    fit = convert.add_fit_object(f"{t.name}_fit_{target.name}", t.vertices, result.deformed_vertices,
                                 t.faces, col)
    summary = result.summary()
    for key in ("iterations", "energy", "fit_residual", "coverage", "scale", "seconds", "side_margin",
                "bending"):
        fit["footlandmarks_" + key] = float(summary[key])
    fit["footlandmarks_side"] = summary["side"]
    fit["footlandmarks_refit"] = summary["refit"]        # "", "kept" or "dropped" (Result.refit)
    fit["footlandmarks_repose"] = summary["repose"]      # the same for other poses (Result.repose)
    for name, m in result.measurements.items():
        if m.value is not None:
            fit[MEASURE_PREFIX + name] = float(m.value)
    if quality is not None:
        for name, q in quality.items():
            fit["footlandmarks_fit_quality_" + name] = float(q)
    fit["footlandmarks_warnings"] = "\n".join(result.warnings)
    fit["footlandmarks_template"] = t.name
    for ours in (fit, col):
        ours["footlandmarks_target"] = target.name
        ours[convert.SCAN_REF] = target
    left_out = None
    if result.scan_kept is not None:
        # what the registration left out (a floor, a leg), as a copy in world space, so the
        # user sees it; the scan itself is not touched
        gone = ~result.scan_kept
        left_out = convert.object_from_numpy(f"{target.name}_left_out", X[gone],
                                             faces_within(FX, gone), col)
        left_out["footlandmarks_left_out_points"] = int(gone.sum())
        left_out.display_type = 'WIRE'
    return {"collection": col, "empties": empties, "fit": fit, "left_out": left_out}


def templates_in(collection_name: str, exclude) -> list:
    col = bpy.data.collections.get(collection_name)
    if col is None:
        raise UserError(f"no collection named '{collection_name}' for the templates")
    out = [o for o in col.all_objects if o.type == 'MESH' and o is not exclude and convert.landmark_empties(o)]
    if not out:
        raise UserError(f"the collection '{collection_name}' holds no annotated template meshes")
    return out


class FOOTLM_PG_scan_name(bpy.types.PropertyGroup):
    """One scan of a Selected Scans run, by name (kept on the operator for Adjust Last Operation)."""


def made_by_a_prediction(ob) -> bool:
    """What a prediction made (fitted copies, left-out points): never a scan to predict on."""
    return ob.get("footlandmarks_template") is not None or ob.get("footlandmarks_left_out_points") is not None


def selected_scans(context, template) -> list:
    """The selected meshes a Selected Scans run puts landmarks on, by name: all but the template
    and what earlier predictions made."""
    scans = [o for o in (context.selected_objects or [])
             if convert.is_scan_type(o) and o != template and not made_by_a_prediction(o)]
    return sorted(scans, key=lambda o: o.name)


def selection_template(context, name: str):
    """The template of a Selected Scans run: named, else the panel's, else the active mesh
    when it has landmarks (select the scans, then the template last)."""
    settings = getattr(context.scene, "footlandmarks", None)
    if name:
        template = bpy.data.objects.get(name)
        if template is None:
            raise UserError(f"no object named '{name}' for the template")
    elif settings is not None and settings.template is not None:
        template = settings.template
    elif context.active_object is not None and convert.landmark_empties(context.active_object):
        template = context.active_object
    else:
        raise UserError("no template: pick it in the Foot panel, or select the scans and then the "
                        "template (active)")
    if template.type != 'MESH':
        raise UserError(f"the template '{template.name}' is {_a_type(template)}, not a mesh")
    return template


class FOOTLM_OT_predict(RegistrationOptions, bpy.types.Operator):
    """Deform the template onto the scan and put the template's landmarks on the scan"""

    bl_idname = "footlandmarks.predict"
    bl_label = "Predict Landmarks"
    bl_options = {'REGISTER', 'UNDO'}

    # SKIP_SAVE: Blender would otherwise fill the objects in from the last run wherever a
    # button or F3 leaves them unset, instead of the panel's pickers or the selection
    template: StringProperty(name="Template", default="", options={'SKIP_SAVE'},
                             description="Template object name (default: panel choice or the other selected mesh)")
    target: StringProperty(name="Scan", default="", options={'SKIP_SAVE'},
                           description="Scan object name (default: panel choice or the active object)")
    templates: StringProperty(name="Template Collection", default="", options={'SKIP_SAVE'},
                              description="Also register every annotated mesh in this collection and "
                                          "keep the best fit (per-landmark spread as confidence)")
    selected_scans: BoolProperty(name="Selected Scans", default=False, options={'SKIP_SAVE'},
                                 description="Put the landmarks on every selected mesh except the "
                                             "template, one scan after another")
    scans: CollectionProperty(type=FOOTLM_PG_scan_name, options={'HIDDEN', 'SKIP_SAVE'})

    def draw(self, context):
        """Adjust Last Operation: the panel's layout, not every property in a flat list
        (where Nodes... looked editable without Custom Settings and Combine without templates)."""
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        col = layout.column(align=True)
        col.prop_search(self, "template", bpy.data, "objects")
        if self.selected_scans:
            col.label(text=f"{len(self.scans)} selected scans")
        else:
            col.prop_search(self, "target", bpy.data, "objects")
        col.prop_search(self, "templates", bpy.data, "collections", text="Extra")
        if self.templates:
            col.prop(self, "combine")
        draw_options(layout, self)

    # ------------------------------------------------------------------ which objects

    def _objects(self, context):
        """(template, [scans], extra templates). The names are kept on the operator, so
        Adjust Last Operation and Repeat run on these objects even where the panel's pickers
        or the selection say otherwise by then."""
        if self.selected_scans and len(self.scans):            # a re-run: the same scans
            template = selection_template(context, self.template)
            targets = [resolve_objects(context, template.name, n.name)[1] for n in self.scans]
        elif self.selected_scans:
            template = selection_template(context, self.template)
            targets = selected_scans(context, template)
            if not targets:
                raise UserError("no scans selected: select the scans (meshes or point clouds) "
                                "besides the template")
            self.scans.clear()
            for o in targets:
                self.scans.add().name = o.name
        else:
            template, target = resolve_objects(context, self.template, self.target)
            targets = [target]
            self.target = target.name
        self.template = template.name
        extra = []
        if self.templates:
            extra = [o for o in templates_in(self.templates, targets[0] if len(targets) == 1 else None)
                     if o is not template and o not in targets]
        return template, targets, extra

    # ------------------------------------------------------------------ in the window

    def invoke(self, context, event):
        """From the panel's button or the menu: the registration runs on a worker thread while
        the window stays live (the view can be turned, the status bar and the panel show the
        stage), Esc cancels. Without a window (background mode) it runs as execute() does."""
        settings = getattr(context.scene, "footlandmarks", None)
        if settings is not None:
            copy_options(settings, self)
        if not can_run_in_window(context):
            return self.execute(context)
        try:
            template, targets, extra = self._objects(context)
        except UserError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        self._queue = [t.name for t in targets]
        self._n, self._written, self._failed = len(targets), [], []
        self._extra = [o.name for o in extra]
        self._t0 = time.perf_counter()
        self._job = None
        if not self._start_next(context):
            return self._end(context)
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.25, window=context.window)    # progress 4 times a second
        wm.modal_handler_add(self)
        self._show_progress(context)
        return {'RUNNING_MODAL'}

    def _start_next(self, context) -> bool:
        """Start the next scan's registration on the worker; False when none is left. A scan
        the scene cannot give (empty, gone) is reported and skipped."""
        while self._queue:
            name = self._queue.pop(0)
            try:
                template = bpy.data.objects.get(self.template)
                target = bpy.data.objects.get(name)
                if template is None or target is None:
                    raise UserError(f"'{self.template if template is None else name}' went while "
                                    "the landmarks were computed")
                extra = [bpy.data.objects[n] for n in self._extra if n in bpy.data.objects]
                inputs = gather_inputs(context, template, target, extra)
            except UserError as e:
                self._failed.append((name, str(e)))
                continue
            options, combine, both = to_options(self), self.combine.lower(), self.both_feet
            self._job = Job(lambda progress: compute_prediction(inputs, options, progress, combine, both),
                            stage="checking the scan")      # what the core does before its first report
            self._inputs, self._current, self._scan_t0 = inputs, name, time.perf_counter()
            self._label = f"scan {self._n - len(self._queue)} of {self._n}" if self._n > 1 else ""
            _running.update(job=self._job, label=self._label)
            return True
        self._job = None
        return False

    def modal(self, context, event):
        job = self._job
        if event.type == 'ESC' and event.value == 'PRESS':
            job.cancel()
            self._queue.clear()
            self._stop(context)
            self.report({'INFO'}, "Prediction cancelled; " + (
                f"kept the {len(self._written)} scan(s) done before" if self._written
                else "nothing was changed"))
            return self._end(context)
        if event.type == 'TIMER' and job.done:
            self._take(context, job)
            if self._start_next(context):
                self._show_progress(context)
                return {'RUNNING_MODAL'}
            self._stop(context)
            return self._end(context)
        if event.type == 'TIMER':
            self._show_progress(context)
        if event.type.startswith("TIMER") or event.type in NAVIGATION or event.value == 'NOTHING':
            return {'PASS_THROUGH'}
        # clicks and keys (Ctrl+Z, delete, another Predict) wait until the prediction is in:
        # they would change the scene it is being computed for
        return {'RUNNING_MODAL'}

    def cancel(self, context):
        """Blender ends the operator itself (a file loaded, the window closed)."""
        if self._job is not None:
            self._job.cancel()
        self._stop(context)

    def _take(self, context, job):
        """Write a finished scan's result (main thread), or note why it has none."""
        name = self._current
        if job.error is not None:
            self._failed.append((name, failure_text(job)))
            return
        target = bpy.data.objects.get(name)
        if not convert.is_scan_type(target):
            self._failed.append((name, f"the scan '{name}' went while its landmarks were "
                                       "computed; nothing was written"))
            return
        made = write_prediction(context, target, self._inputs, job.value, write_other_foot=True,
                                replace=self.replace)
        self._written.append((target, made, time.perf_counter() - self._scan_t0))

    def _end(self, context):
        """Report what was made; FINISHED when anything was (one undo step for all of it)."""
        self._report_all(context, self._written, self._failed, time.perf_counter() - self._t0)
        return {'FINISHED'} if self._written else {'CANCELLED'}

    def _show_progress(self, context):
        job = self._job
        if job is None:
            return
        label = self._label
        text = (f"Predicting landmarks on '{self._current}'{' (' + label + ')' if label else ''}: "
                f"{job.stage} {100 * job.fraction:.0f} %   (Esc: cancel)")
        if context.workspace is not None:
            context.workspace.status_text_set(text)
        redraw_sidebars(context.window)               # the panel's progress bar

    def _stop(self, context):
        stop_in_window(context, self._timer)

    # ------------------------------------------------------------------ at once

    def execute(self, context):
        """Scripts, Adjust Last Operation, background mode: the whole prediction at once."""
        t0 = time.perf_counter()
        wm = context.window_manager
        written, failed = [], []
        wm.progress_begin(0, 100)
        try:
            template, targets, extra = self._objects(context)
            for i, target in enumerate(targets):
                t1 = time.perf_counter()
                try:
                    made = run_prediction(
                        context, template, target, to_options(self),
                        progress=lambda f, stage: wm.progress_update(int(100 * (i + f) / len(targets))),
                        extra_templates=extra, combine=self.combine.lower(),
                        both_feet=self.both_feet, write_other_foot=True, replace=self.replace)
                except UserError as e:
                    failed.append((target.name, str(e)))
                    continue
                written.append((target, made, time.perf_counter() - t1))
        except UserError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        finally:
            wm.progress_end()
        self._report_all(context, written, failed, time.perf_counter() - t0)
        return {'FINISHED'} if written else {'CANCELLED'}

    def _report_all(self, context, written, failed, seconds):
        # one scan: its failure is an ERROR (a script gets the RuntimeError); of several, the
        # others were still written, so each failure is a WARNING unless all failed
        several = len(written) + len(failed) > 1
        for name, why in failed:
            self.report({'WARNING'} if several and written else {'ERROR'},
                        f"'{name}': {why}" if several else why)
        for target, made, t in written:
            self._report_made(context, made, target, t)
        if several and written:
            self.report({'INFO'}, f"Predicted landmarks on {len(written)} of "
                                  f"{len(written) + len(failed)} scans in {seconds:.1f} s")

    def _report_made(self, context, made, target, seconds):
        r, other = made["result"], made["other_foot"]
        worst = max(r.landmark_distance.values())
        for w in r.warnings:
            self.report({'WARNING'}, w)
        if self.both_feet and other is not None:
            self.report({'INFO'}, f"Both feet: the other foot's landmarks are in 'Landmarks "
                                  f"{target.name} (other foot)' ({other.side} side)")
        elif self.both_feet and r.feet_in_scan == 2:
            self.report({'WARNING'}, "Both Feet works with one template; with several, run again "
                                     "with Other Foot for the second foot")
        side = "mirrored template (opposite foot)" if r.side == "mirrored" else "same side as template"
        if made["fit_quality"] is not None:
            side += (f"; best of {len(made['fit_quality'])} templates: '{made['template']}'"
                     + (", landmarks = median over templates" if self.combine == 'MEDIAN' else ""))
        self.report({'INFO'}, f"Predicted {len(r.names)} landmarks on '{target.name}' in "
                              f"{seconds:.1f} s: {side}, fit residual "
                              f"{convert.length_text(context.scene, r.fit_residual)}, farthest "
                              f"landmark {convert.length_text(context.scene, worst)} from the scan")


def redraw_sidebars(window):
    """Redraw the 3D views' sidebars only (the progress bar), not the whole views: drawing
    takes CPU from the registration's thread."""
    for area in (window.screen.areas if window is not None else ()):
        if area.type == 'VIEW_3D':
            for region in area.regions:
                if region.type == 'UI':
                    region.tag_redraw()


# what a running prediction lets through to the window: looking around, never editing
NAVIGATION = {'MOUSEMOVE', 'INBETWEEN_MOUSEMOVE', 'MIDDLEMOUSE', 'WHEELUPMOUSE', 'WHEELDOWNMOUSE',
              'WHEELINMOUSE', 'WHEELOUTMOUSE', 'TRACKPADPAN', 'TRACKPADZOOM', 'MOUSEROTATE',
              'MOUSESMARTZOOM', 'NDOF_MOTION', 'WINDOW_DEACTIVATE'}
NAVIGATION |= {f"NUMPAD_{k}" for k in (*"0123456789", "PERIOD", "PLUS", "MINUS", "SLASH", "ASTERIX")}

# the prediction running in the window, for the panel (one at a time: the modal operator
# holds the window's input until it ends)
_running = {"job": None, "label": ""}


def running_job():
    """(job, "scan i of n" or "") of the prediction running in the window, or (None, "")."""
    return _running["job"], _running["label"]


def can_run_in_window(context) -> bool:
    """Whether an operator can run on a worker thread with the window live: there is a window,
    Blender is not in background mode, and nothing else runs there (one at a time)."""
    return context.window is not None and not bpy.app.background and _running["job"] is None


def set_running(job, label: str) -> None:
    """What runs in the window now (a calibration too), for the panel; None when nothing."""
    _running.update(job=job, label=label)


def stop_in_window(context, timer) -> None:
    """A window job has ended: nothing runs, its timer and status text go, the panel redraws."""
    set_running(None, "")
    context.window_manager.event_timer_remove(timer)
    # from cancel() (a file being loaded) the window or workspace may be gone already
    if context.workspace is not None:
        context.workspace.status_text_set(None)
    redraw_sidebars(context.window)


def failure_text(job) -> str:
    """What to tell the user of a failed window job: the message of an error they can act on
    (UserError, FootLandmarksError), else that it was internal (the traceback to the console)."""
    if isinstance(job.error, (UserError, FootLandmarksError)):
        return str(job.error)
    print(job.details, file=sys.stderr)
    return (f"footlandmarks stopped on an internal error ({type(job.error).__name__}: "
            f"{job.error}); the traceback is in the system console")


class FOOTLM_OT_import_landmarks(bpy.types.Operator, ImportHelper):
    """Add Empties from a landmark file (JSON or CSV, world coordinates) to the active mesh"""

    bl_idname = "footlandmarks.import_landmarks"
    bl_label = "Import Landmarks"
    bl_options = {'REGISTER', 'UNDO'}

    filter_glob: StringProperty(default="*.json;*.csv", options={'HIDDEN'})
    filename_ext = ".json"
    object_name: StringProperty(name="Object", default="",
                                description="Mesh to annotate (default: the active object)")
    replace: BoolProperty(name="Replace Existing", default=False,
                          description="Remove the object's landmark Empties with the same ids first")

    def execute(self, context):
        ob = bpy.data.objects.get(self.object_name) if self.object_name else context.active_object
        if ob is None or ob.type != 'MESH':
            self.report({'ERROR'}, "choose a mesh object to annotate (make it active)")
            return {'CANCELLED'}
        try:
            lm = read_landmark_file(bpy.path.abspath(self.filepath))
        except FootLandmarksError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        existing = {convert.landmark_name(e): e for e in convert.landmark_empties(ob)}
        clash = sorted(set(existing) & set(lm))
        if clash and not self.replace:
            self.report({'ERROR'}, f"'{ob.name}' already has landmarks {clash}; enable Replace Existing")
            return {'CANCELLED'}
        for name in clash:
            bpy.data.objects.remove(existing[name])
        col = ob.users_collection[0] if ob.users_collection else context.scene.collection
        convert.add_landmark_empties(ob, lm, col)
        self.report({'INFO'}, f"Added {len(lm)} landmarks to '{ob.name}'")
        return {'FINISHED'}


class FOOTLM_OT_add_landmark(bpy.types.Operator):
    """Add a landmark Empty to the active mesh at the 3D cursor, on the mesh's surface
    (place the cursor with Shift+Right-click), for annotating a template"""

    bl_idname = "footlandmarks.add_landmark"
    bl_label = "Add Landmark at Cursor"
    bl_options = {'REGISTER', 'UNDO'}

    name: StringProperty(name="Landmark", default="", description="The landmark's id, e.g. heel")
    object_name: StringProperty(name="Object", default="",
                                description="Mesh to annotate (default: the active object, or the "
                                            "mesh of the active landmark Empty)")
    snap: BoolProperty(name="Snap to Surface", default=True,
                       description="Put it on the mesh's surface point nearest the cursor (modifiers "
                                   "and shape keys applied, as Predict sees the mesh)")
    replace: BoolProperty(name="Replace Existing", default=False,
                          description="Move the landmark there if the mesh already has one of this id")

    def execute(self, context):
        ob = bpy.data.objects.get(self.object_name) if self.object_name else context.active_object
        if ob is not None:
            ob = convert.landmark_owner(ob)    # an Empty just added is active: keep annotating its mesh
        if ob is None or ob.type != 'MESH':
            self.report({'ERROR'}, "make the mesh to annotate the active object")
            return {'CANCELLED'}
        name = self.name.strip()
        if not name:
            self.report({'ERROR'}, "type the landmark's name first (its id, e.g. heel)")
            return {'CANCELLED'}
        existing = [e for e in convert.landmark_empties(ob) if convert.landmark_name(e) == name]
        if existing and not self.replace:
            self.report({'ERROR'}, f"'{ob.name}' already has a landmark '{name}'; enable Replace "
                                   "Existing or choose another name")
            return {'CANCELLED'}
        where = context.scene.cursor.location.copy()
        if self.snap:
            depsgraph = context.evaluated_depsgraph_get()
            world, evaluated = ob.matrix_world, ob.evaluated_get(depsgraph)
            found = False
            if len(evaluated.data.polygons):      # else Blender raises "could not create ..."
                found, local, _, _ = evaluated.closest_point_on_mesh(world.inverted() @ where,
                                                                     depsgraph=depsgraph)
            if not found:
                self.report({'ERROR'}, f"'{ob.name}' has no faces to snap to; turn Snap to Surface off")
                return {'CANCELLED'}
            where = world @ local
        others = convert.landmark_empties(ob)      # beside them, as large as they are
        size = others[0].empty_display_size if others else 0.015 * max(ob.dimensions.length, 1e-6)
        homes = [c for e in others for c in e.users_collection] + list(ob.users_collection)
        col = homes[0] if homes else context.scene.collection
        for e in existing:
            bpy.data.objects.remove(e)
        convert.add_landmark_empties(ob, {name: where}, col, size=size)
        settings = getattr(context.scene, "footlandmarks", None)
        if settings is not None and settings.landmark_name == self.name:
            # the panel's field moves on to the next name the other templates have
            nxt = landmark_suggestions(context)
            settings.landmark_name = nxt[0] if nxt else ""
        self.report({'INFO'}, f"Added landmark '{name}' to '{ob.name}'")
        return {'FINISHED'}


class FOOTLM_OT_select_landmark(bpy.types.Operator):
    """Select this landmark's Empty (alone) and make it active"""

    bl_idname = "footlandmarks.select_landmark"
    bl_label = "Select Landmark"
    bl_options = {'REGISTER', 'UNDO'}

    empty: StringProperty(name="Empty", default="", options={'SKIP_SAVE'})

    def execute(self, context):
        e = bpy.data.objects.get(self.empty)
        if e is None or e.name not in context.view_layer.objects:
            self.report({'ERROR'}, f"no landmark Empty '{self.empty}' in this view layer")
            return {'CANCELLED'}
        if not e.visible_get():
            self.report({'WARNING'}, f"'{e.name}' is hidden; unhide it to see or move it")
        for o in context.selected_objects:
            o.select_set(False)
        e.select_set(True)
        context.view_layer.objects.active = e
        return {'FINISHED'}


class FOOTLM_OT_export_landmarks(bpy.types.Operator, ExportHelper):
    """Write the active object's landmarks (world coordinates) to JSON or CSV"""

    bl_idname = "footlandmarks.export_landmarks"
    bl_label = "Export Landmarks"

    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json;*.csv", options={'HIDDEN'})
    object_name: StringProperty(name="Object", default="",
                                description="Object whose landmark Empties to export (default: active)")
    file_format: EnumProperty(name="Format", items=[('AUTO', "From Extension", ""),
                                                    ('JSON', "JSON", ""), ('CSV', "CSV", "")],
                              default='AUTO')

    def execute(self, context):
        ob = bpy.data.objects.get(self.object_name) if self.object_name else context.active_object
        if ob is None:
            self.report({'ERROR'}, "no object to export landmarks from")
            return {'CANCELLED'}
        # a landmark Empty or a fitted copy clicked in the viewport: its scan's landmarks, as
        # the panel shows them
        active, ob = ob, convert.landmark_owner(ob)
        empties, chosen = convert.one_set(convert.landmark_empties(ob), active)
        if not empties:
            self.report({'ERROR'}, f"'{ob.name}' has no landmark Empties")
            return {'CANCELLED'}
        if chosen is not None and active not in empties:
            self.report({'WARNING'}, f"'{ob.name}' holds several predictions (Replace Previous "
                                     f"off); exported the newest, '{chosen}' (select one of "
                                     "another's Empties to export that one)")
        lm = convert.read_landmarks(ob, empties)
        path = bpy.path.abspath(self.filepath)
        fmt = self.file_format
        if fmt == 'AUTO':
            fmt = 'CSV' if path.lower().endswith(".csv") else 'JSON'
        # a prediction's per-landmark diagnostics, as the batch's files have them
        columns = {key: {convert.landmark_name(e): e.get(key) for e in empties}
                   for key in ("distance_to_scan", "in_scan", "distortion", "distorted")}
        columns = {k: v for k, v in columns.items() if any(x is not None for x in v.values())}
        try:
            if fmt == 'CSV':
                write_landmarks_csv(path, lm, columns or None)
            else:
                write_landmarks_json(path, lm, object=ob.name)
        except OSError as e:
            self.report({'ERROR'}, f"cannot write {path}: {e.strerror}")
            return {'CANCELLED'}
        self.report({'INFO'}, f"Wrote {len(lm)} landmarks to {os.path.basename(path)}")
        return {'FINISHED'}


classes = (FOOTLM_PG_scan_name, FOOTLM_OT_predict, FOOTLM_OT_import_landmarks, FOOTLM_OT_add_landmark,
           FOOTLM_OT_select_landmark,
           FOOTLM_OT_export_landmarks)

register, unregister = bpy.utils.register_classes_factory(classes)
