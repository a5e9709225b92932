"""Calibrate Template: the template's landmarks moved to where the landmarks on scans you
checked say they are (core/calibration.py), as a calibrated copy of the template."""

import bpy
from bpy.props import StringProperty

from . import convert
from .core import FootLandmarksError
from .core.calibration import calibrate
from .operators import UserError, _template_arrays, made_by_a_prediction, selection_template
from .props import RegistrationOptions, copy_options, to_options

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

    def invoke(self, context, event):
        settings = getattr(context.scene, "footlandmarks", None)
        if settings is not None:
            copy_options(settings, self)          # the settings its predictions will use
        return self.execute(context)

    def execute(self, context):
        wm = context.window_manager
        try:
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
                X, FX = convert.world_mesh(scan, depsgraph)
                if len(X) == 0:
                    raise UserError(f"the scan '{scan.name}' is empty")
                cases.append((scan.name, X, FX, convert.read_landmarks(scan, scan_landmarks(scan))))
            wm.progress_begin(0, len(cases))
            try:
                cal = calibrate(t.vertices, t.landmarks, cases, template_faces=t.faces,
                                options=to_options(self),
                                progress=lambda i, n, name: wm.progress_update(i))
            finally:
                wm.progress_end()
        except UserError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        except FootLandmarksError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        made = write_calibrated(context, template, cal)
        for name, why in cal.left_out:
            self.report({'WARNING'}, f"'{name}' was not learnt from: {why}")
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
