"""Calibrate Template: the template's landmarks moved to where the landmarks on scans you
checked say they are (core/calibration.py), as a calibrated copy of the template."""

import bpy
from bpy.props import StringProperty

from . import convert
from .background import Job
from .core import FootLandmarksError
from .core.calibration import calibrate
from .operators import (NAVIGATION, UserError, _template_arrays, can_run_in_window,
                        failure_text, made_by_a_prediction, redraw_sidebars, scan_arrays,
                        selection_template, set_running, stop_in_window)
from .props import RegistrationOptions, copy_options, draw_options, to_options

CALIBRATED = "footlandmarks_calibrated_from"      # on a calibrated copy: the scans it learnt from


def scan_landmarks(scan):
    """The landmark Empties on scan that say where its landmarks are: the ones you put there
    (Add at Cursor, Import), else the newest prediction's (as you left them: moved where it
    was wrong, untouched where it was right)."""
    empties = convert.landmark_empties(scan)
    own = [e for e in empties if "distance_to_scan" not in e.keys()]
    if own:
        return own
    return convert.one_set([e for e in empties if "distance_to_scan" in e.keys()])[0]


def annotated_scans(context, template) -> list:
    """The selected scans (meshes, point clouds) besides the template with landmark Empties;
    never a calibrated template (its Empties are a template's, not a scan's)."""
    return sorted((o for o in (context.selected_objects or [])
                   if convert.is_scan_type(o) and o != template and not made_by_a_prediction(o)
                   and CALIBRATED not in o.keys() and convert.landmark_empties(o)),
                  key=lambda o: o.name)


class FOOTLM_OT_calibrate_template(RegistrationOptions, bpy.types.Operator):
    """Move the template's landmarks to where the landmarks on the selected scans say they are
    (yours, or predictions you corrected): a calibrated copy of the template, in a new
    collection; the template itself is not changed"""

    bl_idname = "footlandmarks.calibrate_template"
    bl_label = "Calibrate Template"
    bl_options = {'REGISTER', 'UNDO'}

    template: StringProperty(name="Template", default="", options={'SKIP_SAVE'},
                             description="Template object name (default: the panel's, or the "
                                         "active mesh with landmarks)")

    def draw(self, context):
        """Adjust Last Operation: the template and the panel's options, as Predict shows them."""
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        layout.prop_search(self, "template", bpy.data, "objects")
        draw_options(layout, self)

    def _inputs(self, context):
        """(template, its arrays, the cases) read from the scene; UserError for what is missing."""
        template = selection_template(context, self.template)
        scans = annotated_scans(context, template)
        if len(scans) < 2:
            raise UserError("select at least two scans with landmarks on them besides the "
                            "template: your own (Add at Cursor, Import) or predictions you "
                            "corrected")
        depsgraph = context.evaluated_depsgraph_get()
        t = _template_arrays(template, depsgraph)
        cases = []
        for scan in scans:
            cases.append((scan.name, *scan_arrays(scan, depsgraph),
                          convert.read_landmarks(scan, scan_landmarks(scan))))
        self.template = template.name
        return template, t, cases

    def invoke(self, context, event):
        """From the panel's button: on a worker thread, the window live, Esc cancels (as
        Predict); without a window as execute()."""
        settings = getattr(context.scene, "footlandmarks", None)
        if settings is not None:
            copy_options(settings, self)          # the settings its predictions will use
        if not can_run_in_window(context):
            return self.execute(context)
        try:
            _, t, cases = self._inputs(context)
        except UserError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        options = to_options(self)
        self._job = Job(lambda progress: calibrate(t.vertices, t.landmarks, cases,
                                                   template_faces=t.faces, options=options,
                                                   progress=progress),
                        stage="starting", name="footlandmarks calibration")
        set_running(self._job, "calibrating")
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.25, window=context.window)
        wm.modal_handler_add(self)
        self._show_progress(context)
        return {'RUNNING_MODAL'}

    def modal(self, context, event):
        job = self._job
        if event.type == 'ESC' and event.value == 'PRESS':
            job.cancel()
            self._stop(context)
            self.report({'INFO'}, "Calibration cancelled; nothing was changed")
            return {'CANCELLED'}
        if event.type == 'TIMER' and job.done:
            self._stop(context)
            if job.error is not None:
                self.report({'ERROR'}, failure_text(job))
                return {'CANCELLED'}
            template = bpy.data.objects.get(self.template)
            if template is None:
                self.report({'ERROR'}, f"'{self.template}' went while it was calibrated")
                return {'CANCELLED'}
            return self._finish(context, template, job.value)
        if event.type == 'TIMER':
            self._show_progress(context)
        if event.type.startswith("TIMER") or event.type in NAVIGATION or event.value == 'NOTHING':
            return {'PASS_THROUGH'}
        return {'RUNNING_MODAL'}         # edits wait: they would change what is calibrated

    def cancel(self, context):
        """Blender ends the operator itself (a file loaded, the window closed)."""
        self._job.cancel()
        self._stop(context)

    def _show_progress(self, context):
        job = self._job
        if context.workspace is not None:
            context.workspace.status_text_set(
                f"Calibrating '{self.template}': {job.stage} {100 * job.fraction:.0f} %   "
                "(Esc: cancel)")
        redraw_sidebars(context.window)

    def _stop(self, context):
        stop_in_window(context, self._timer)

    def execute(self, context):
        """Scripts, background mode: at once."""
        wm = context.window_manager
        try:
            template, t, cases = self._inputs(context)
            wm.progress_begin(0, len(cases))
            try:
                cal = calibrate(t.vertices, t.landmarks, cases, template_faces=t.faces,
                                options=to_options(self),
                                progress=lambda f, stage: wm.progress_update(f * len(cases)))
            finally:
                wm.progress_end()
        except (UserError, FootLandmarksError) as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        return self._finish(context, template, cal)

    def _finish(self, context, template, cal):
        made = write_calibrated(context, template, cal)
        for name, why in cal.left_out:
            self.report({'WARNING'}, f"'{name}' was not learnt from: {why}")
        for w in cal.warnings:
            self.report({'WARNING'}, w[0].upper() + w[1:])
        most = max(cal.moved, key=cal.moved.get)
        before = sum(cal.case_errors[c] for c in cal.used) / len(cal.used)
        after = sum(cal.estimated_errors[c] for c in cal.used) / len(cal.used)
        s = context.scene
        self.report({'INFO'}, f"Calibrated '{template.name}' on {len(cal.used)} scans as "
                              f"'{made.name}' (pick it as the Template): {most} moved "
                              f"{convert.length_text(s, cal.moved[most])}; mean error on those scans "
                              f"{convert.length_text(s, before)}, about "
                              f"{convert.length_text(s, after)} calibrated (each scan left out of "
                              "its own calibration)")
        return {'FINISHED'}


def write_calibrated(context, template, cal):
    """A linked copy of the template (the same mesh) with the calibrated landmark Empties, in a
    new collection "Calibrated <template>"."""
    col = convert.new_collection(f"Calibrated {template.name}")
    ob = template.copy()                   # the object only: its mesh is shared, not copied
    ob.name = f"{template.name}_calibrated"
    ob.parent = None
    ob.matrix_world = template.matrix_world.copy()
    for key in [k for k in ob.keys() if k.startswith("footlandmarks")]:
        del ob[key]
    col.objects.link(ob)
    ob[CALIBRATED] = ", ".join(cal.used)
    old = convert.landmark_empties(template)
    size = old[0].empty_display_size if old else None
    convert.add_landmark_empties(ob, cal.landmarks, col, size=size,
                                 extra={"calibration_moved": cal.moved,
                                        "calibration_share": cal.shrink})
    return ob


classes = (FOOTLM_OT_calibrate_template,)

register, unregister = bpy.utils.register_classes_factory(classes)
