"""Registration settings shared by the sidebar panel and the predict operator."""

import bpy
from bpy.props import (BoolProperty, EnumProperty, FloatProperty, IntProperty, PointerProperty,
                       StringProperty)

from . import convert
from .core.options import Options

PRESETS = [
    ('OURS', "Ours", "Improved method: even node cover, stiff-to-soft schedule, point-to-plane, "
     "both-way correspondences, affine start"),
    ('PAPER', "Paper", "The published method: 500 random nodes, k = 10, alpha = 2000, "
     "closest points, node-wise solver"),
]


def _is_mesh(self, obj):
    return obj is not None and obj.type == 'MESH'


def _is_scan(self, obj):
    return convert.is_scan_type(obj)


_OURS = Options()


class RegistrationOptions:
    """Mix-in: the options a user may change, on the operator and on the scene settings."""

    preset: EnumProperty(name="Method", items=PRESETS, default='OURS',
                         description="Registration settings to start from")
    customize: BoolProperty(name="Custom Settings", default=False,
                            description="Use the values below instead of the method's own")
    n_nodes: IntProperty(name="Nodes", default=_OURS.n_nodes, min=8, soft_max=2000,
                         description="Deformation graph nodes sampled on the template")
    k: IntProperty(name="Neighbours", default=_OURS.k, min=1, max=32,
                   description="Nodes that move each vertex and landmark")
    alpha: FloatProperty(name="Alpha", default=_OURS.alpha, min=1e-3, soft_max=1e5,
                         description="Weight of the data term against smoothness "
                                     "(normalised frame, so independent of units)")
    iterations: IntProperty(name="Iterations", default=_OURS.iterations, min=1, soft_max=100,
                            description="ICP iterations per stiffness stage")
    snap: BoolProperty(name="Snap to Scan", default=False,
                       description="Project each predicted landmark onto the scan surface")
    other_foot: BoolProperty(name="Other Foot", default=False,
                             description="When the scan holds two feet: put the landmarks on the "
                                         "one left out by default (the other side's, or the worse "
                                         "fit of two same-side feet)")
    both_feet: BoolProperty(name="Both Feet", default=False,
                            description="When the scan holds two feet: landmarks on both, each "
                                        "foot's in a collection of its own (one pass; one template)")
    replace: BoolProperty(name="Replace Previous", default=True,
                          description="Predicting again on a scan first removes its earlier "
                                      "predictions (their collections, landmark Empties and fitted "
                                      "copies; nothing else); off: keep them side by side")
    side: EnumProperty(name="Side", default='AUTO', items=[
        ('AUTO', "Detect", "Detect whether the scan is the template's side or the mirror image"),
        ('SAME', "Same as Template", "The scan is the same foot (left/right) as the template"),
        ('MIRRORED', "Opposite", "The scan is the other foot: mirror the template")],
        description="Left/right handling")
    combine: EnumProperty(name="Combine", default='BEST', items=[
        ('BEST', "Best Fit", "Landmarks of the template that fits the scan best"),
        ('MEDIAN', "Median", "Per-landmark median over all templates (needs 3 or more to help; "
         "more accurate on footbench)")],
        description="With several templates: how their predictions become one")


OPTION_PROPS = ("preset", "customize", "n_nodes", "k", "alpha", "iterations", "snap", "side", "combine",
                "other_foot", "both_feet", "replace")  # the last two: the operator's, not Options fields


def to_options(p) -> Options:
    """An Options from any RegistrationOptions holder (operator or scene settings)."""
    opts = Options.preset("paper" if p.preset == 'PAPER' else "ours")
    changes = dict(snap_landmarks=bool(p.snap), side=p.side.lower(), other_foot=bool(p.other_foot))
    if p.customize:
        changes.update(n_nodes=int(p.n_nodes), k=int(p.k), alpha=float(p.alpha),
                       iterations=int(p.iterations))
    return opts.replace(**changes)


def draw_options(layout, p) -> None:
    """The options of any RegistrationOptions holder: the panel's box (scene settings) and
    the operator's Adjust Last Operation panel draw the same layout."""
    layout.prop(p, "preset")
    layout.prop(p, "side")
    row = layout.row(align=True)                  # one row with Side squeezed it to "De..."
    row.prop(p, "other_foot", toggle=True)
    row.prop(p, "both_feet", toggle=True)
    layout.prop(p, "customize")
    sub = layout.column(align=True)
    sub.enabled = p.customize                     # the method's own values are used otherwise
    for name in ("n_nodes", "k", "alpha", "iterations"):   # two a row cut "Alpha" to "Alp..."
        sub.prop(p, name)
    layout.prop(p, "snap")
    layout.prop(p, "replace")


def copy_options(src, dst) -> None:
    for name in OPTION_PROPS:
        setattr(dst, name, getattr(src, name))


def landmark_suggestions(context) -> list:
    """Landmark ids other annotated meshes in the file have and the active mesh lacks (when
    annotating a second template, the first one's names), in the first such mesh's order."""
    ob = context.active_object
    owner = convert.landmark_owner(ob) if ob is not None else None
    have = {convert.landmark_name(e) for e in convert.landmark_empties(owner)} if owner else set()
    out = []
    for other in bpy.data.objects:
        if other.type != 'MESH' or other == owner:
            continue
        for e in convert.landmark_empties(other):
            name = convert.landmark_name(e)
            if convert.LANDMARK_ID in e.keys() and name not in have and name not in out:
                out.append(name)
    return out


def _search_names(self, context, edit_text):
    return [n for n in landmark_suggestions(context) if edit_text.lower() in n.lower()]


class FOOTLM_PG_settings(RegistrationOptions, bpy.types.PropertyGroup):
    template: PointerProperty(name="Template", type=bpy.types.Object, poll=_is_mesh,
                              description="Annotated template foot (a mesh with landmark Empties)")
    target: PointerProperty(name="Scan", type=bpy.types.Object, poll=_is_scan,
                            description="Scan to put the landmarks on (a mesh or a point cloud)")
    templates: PointerProperty(name="More Templates", type=bpy.types.Collection,
                               description="Optional: a collection of annotated templates; each is "
                                           "registered and the best fit kept")
    landmark_name: StringProperty(name="Landmark", default="", search=_search_names,
                                  search_options={'SUGGESTION'},
                                  description="Id of the landmark Add at Cursor puts on the active "
                                              "mesh (offers the names other templates have)")


classes = (FOOTLM_PG_settings,)


_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)


def register():
    _register_classes()
    bpy.types.Scene.footlandmarks = PointerProperty(type=FOOTLM_PG_settings)


def unregister():
    del bpy.types.Scene.footlandmarks
    _unregister_classes()
