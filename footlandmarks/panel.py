"""The sidebar: View3D > Sidebar > Foot."""

import bpy

from . import convert
from .calibrate_operator import annotated_scans
from .core.calibration import FEW_SCANS
from .operators import running_job, selected_scans
from .props import copy_options, draw_options


class _FootPanel:
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "Foot"


class FOOTLM_PT_main(_FootPanel, bpy.types.Panel):
    bl_label = "Foot Landmarks"
    bl_idname = "FOOTLM_PT_main"

    def draw(self, context):
        s = context.scene.footlandmarks
        layout = self.layout
        job, label = running_job()
        top = layout.column()
        top.enabled = job is None       # greyed while a prediction holds the window's input
        col = top.column(align=True)
        col.prop(s, "template")
        col.prop(s, "target")
        col.prop(s, "templates", text="Extra")      # "More Templates" does not fit the sidebar
        if s.templates is not None:
            col.prop(s, "combine")
        draw_options(top.box(), s)
        if job is not None:          # Predict pressed: its progress until it is in
            col = layout.column()
            col.progress(factor=job.fraction, type='BAR',
                         text=f"{label + ': ' if label else ''}{job.stage} {100 * job.fraction:.0f} %")
            col.label(text="Esc to cancel", icon='TIME')        # the scan: in the status bar
            return
        row = layout.row()
        row.scale_y = 1.4
        row.enabled = s.template is not None and s.target is not None
        op = row.operator("footlandmarks.predict", icon='EMPTY_AXIS')
        if s.template is not None and s.target is not None:
            op.template, op.target = s.template.name, s.target.name
            op.templates = s.templates.name if s.templates is not None else ""
            copy_options(s, op)
        # several scans selected besides the template: all of them, one after another
        scans = selected_scans(context, s.template) if s.template is not None else []
        if len(scans) > 1:
            op = layout.operator("footlandmarks.predict", icon='EMPTY_AXIS',
                                 text=f"Predict on {len(scans)} Selected Scans")
            op.template, op.selected_scans = s.template.name, True
            op.templates = s.templates.name if s.templates is not None else ""
            copy_options(s, op)
        # two or more selected scans carry landmarks (yours, or predictions you corrected)
        annotated = annotated_scans(context, s.template) if s.template is not None else []
        if len(annotated) > 1:
            op = layout.operator("footlandmarks.calibrate_template", icon='TOOL_SETTINGS',
                                 text=f"Calibrate Template on {len(annotated)} Scans")
            op.template = s.template.name
            copy_options(s, op)
            if len(annotated) < FEW_SCANS:     # a few scans can make it worse: say so first
                layout.label(text=f"Fewer than {FEW_SCANS} scans: it may not help", icon='INFO')


class FOOTLM_PT_landmarks(_FootPanel, bpy.types.Panel):
    bl_label = "Landmarks of Active Object"
    bl_idname = "FOOTLM_PT_landmarks"
    bl_parent_id = "FOOTLM_PT_main"

    def draw(self, context):
        layout = self.layout
        ob = context.active_object
        if ob is None:
            layout.label(text="No active object")
            return
        active, ob = ob, convert.landmark_owner(ob)
        if ob is not active:
            layout.label(text=ob.name, icon='OUTLINER_OB_MESH')
        empties = convert.landmark_empties(ob)
        if not empties:
            layout.label(text=f"'{ob.name}' has no landmark Empties", icon='INFO')
        col = layout.column(align=True)
        scene = context.scene
        if any(e.get("distance_to_scan") is not None for e in empties):
            row = col.row()
            row.label(text="Landmark")
            row.label(text="To Scan")
            if any(e.get("spread") is not None for e in empties):
                row.label(text="Spread")
        group = convert.collection_of
        # several predictions kept side by side (Replace Previous off): one heading each,
        # so the same names do not run together
        several = len({group(e) for e in empties}) > 1
        heading = None
        for e in sorted(empties, key=lambda e: (group(e), e.name)) if several else empties:
            if several and group(e) != heading:
                heading = group(e)
                col.label(text=heading, icon='OUTLINER_COLLECTION')
            row = col.row()
            # a click on the name selects the Empty (then G moves it, numpad . frames it)
            op = row.operator("footlandmarks.select_landmark", text=convert.landmark_name(e),
                              icon='LAYER_ACTIVE' if e == active else 'EMPTY_DATA', emboss=False)
            op.empty = e.name
            d = e.get("distance_to_scan")
            if d is not None:
                # unseen: the scan has no surface there, so the landmark is extrapolated;
                # distorted: the fit stretched the template around it unevenly (wrong feature?)
                row.label(text=convert.length_text(scene, d, 2),
                          icon='HIDE_ON' if not e.get("in_scan", 1)
                          else 'ERROR' if e.get("distorted", 0) else 'NONE')
            sp = e.get("spread")
            if sp is not None:
                row.label(text=convert.length_text(scene, sp, 2))
        row = layout.row(align=True)
        row.operator("footlandmarks.import_landmarks", icon='IMPORT', text="Import")
        row.operator("footlandmarks.export_landmarks", icon='EXPORT', text="Export")
        # annotating by hand: a name (the other templates' are offered), then the cursor's place
        s = scene.footlandmarks
        row = layout.row(align=True)
        row.prop(s, "landmark_name", text="", icon='EMPTY_DATA')
        sub = row.row(align=True)
        sub.enabled = bool(s.landmark_name.strip())
        op = sub.operator("footlandmarks.add_landmark", icon='PIVOT_CURSOR', text="Add at Cursor")
        op.name = s.landmark_name


class FOOTLM_PT_measurements(_FootPanel, bpy.types.Panel):
    bl_label = "Measurements"
    bl_idname = "FOOTLM_PT_measurements"
    bl_parent_id = "FOOTLM_PT_main"

    def draw(self, context):
        from .operators import MEASURE_PREFIX, fit_objects_for
        layout = self.layout
        ob = context.active_object
        if ob is None:
            layout.label(text="No active object")
            return
        active = ob
        if ob.get("footlandmarks_target") is None:
            ob = convert.landmark_owner(ob)
        fits = fit_objects_for(ob)
        # a landmark Empty: its own prediction's fit; else the scan's newest
        mine = [f for f in fits if active.type == 'EMPTY' and f.users_collection
                and convert.collection_of(active) == convert.collection_of(f)]
        fit = ob if ob.get("footlandmarks_target") else (mine or fits or [None])[-1]
        if fit is None:
            layout.label(text=f"No prediction on '{ob.name}' yet", icon='INFO')
            return
        side = {"same": "same side as template", "mirrored": "opposite side (mirrored)"}
        layout.label(text=f"{convert.landmark_owner(fit).name}: "
                          f"{side.get(fit.get('footlandmarks_side'), fit.get('footlandmarks_side'))}")
        col = layout.column(align=True)
        for key in sorted(k for k in fit.keys() if k.startswith(MEASURE_PREFIX)):
            v = float(fit[key])
            name = key[len(MEASURE_PREFIX):].replace("_", " ")
            text = f"{v:.1f}\u00b0" if name == "big toe angle" else convert.length_text(context.scene, v, 4)
            row = col.row()
            row.label(text=name)
            row.label(text=text)
        warnings = str(fit.get("footlandmarks_warnings", ""))
        for w in filter(None, warnings.split("\n")):
            layout.label(text=w[:90], icon='ERROR')


classes = (FOOTLM_PT_main, FOOTLM_PT_landmarks, FOOTLM_PT_measurements)

register, unregister = bpy.utils.register_classes_factory(classes)
