"""Calibrate Template in Blender: from scans carrying your landmarks (or predictions you
corrected), a calibrated copy of the template; your objects unchanged."""
import numpy as np
import pytest

import bpy
from tests.blender.conftest import annotate, make_object, mesh_bytes
from tests.blender.test_operators import _Recorder
from footlandmarks.core.geometry import rotation_about


def _posed(k):
    """The template in another pose and scale (millimetres), as a scan comes."""
    R = rotation_about(np.array([0.2, 0.3, 1.0]), 0.9 * k + 0.4)
    s, t = 1000 * (1.0 + 0.04 * k), np.array([30.0 * k, -50.0, 12.0])
    return lambda P: s * P @ R.T + t


@pytest.fixture
def scene(template_5k):
    """The template (metres) and three posed copies of it as scans; the annotator puts the heel
    7 mm from the template's along its surface."""
    V, F, L = template_5k
    tmpl = make_object("T", V, F)
    annotate(tmpl, L)
    d = np.linalg.norm(V - L["heel"], axis=1)
    other_heel = V[np.argmin(np.abs(d - 0.007))]
    scans = []
    for k in range(3):
        warp = _posed(k)
        scan = make_object(f"scan_{k}", warp(V), F)
        scans.append((scan, {**{n: warp(p) for n, p in L.items()}, "heel": warp(other_heel)}))
    return tmpl, scans, other_heel


def _select(objects, active):
    for o in bpy.context.selected_objects:
        o.select_set(False)
    for o in objects:
        o.select_set(True)
    bpy.context.view_layer.objects.active = active


def _calibrated(tmpl):
    ob = bpy.data.objects.get(f"{tmpl.name}_calibrated")
    assert ob is not None
    return ob, {e["landmark_id"]: np.array(e.matrix_world.translation[:]) for e in ob.children}


def test_calibrate_from_your_own_landmarks_on_the_scans(scene, addon):
    import sys
    tmpl, scans, other_heel = scene
    for scan, truth in scans:
        annotate(scan, truth)
    before = [mesh_bytes(o) for o in (tmpl, *(s for s, _ in scans))]
    tmpl_children = sorted(c.name for c in tmpl.children)
    _select([s for s, _ in scans] + [tmpl], tmpl)
    # the panel offers it once two annotated scans are selected
    bpy.context.scene.footlandmarks.template = tmpl
    panel = type("P", (), {"layout": _Recorder()})()
    bpy.types.FOOTLM_PT_main.draw(panel, bpy.context)
    assert any(c[0] == "operator" and c[1][0] == "footlandmarks.calibrate_template"
               and c[2]["text"] == "Calibrate Template on 3 Scans" for c in panel.layout.calls)
    assert any(c[0] == "label" and "Fewer than 5 scans" in c[2]["text"] for c in panel.layout.calls)
    assert bpy.ops.footlandmarks.calibrate_template() == {'FINISHED'}
    ob, lm = _calibrated(tmpl)
    assert ob.data == tmpl.data                                  # the same mesh, linked
    assert ob.users_collection[0].name == "Calibrated T" and len(ob.children) == 12
    assert np.linalg.norm(lm["heel"] - other_heel) < 0.0015
    moved = {e["landmark_id"]: e["calibration_moved"] for e in ob.children}
    assert abs(moved["heel"] - 0.007) < 0.0015 and max(v for n, v in moved.items() if n != "heel") < 0.0008
    assert [mesh_bytes(o) for o in (tmpl, *(s for s, _ in scans))] == before
    assert sorted(c.name for c in tmpl.children) == tmpl_children
    # selected again beside the scans, the copy is no annotated scan
    ob.select_set(True)
    annotated_scans = sys.modules[addon + ".calibrate_operator"].annotated_scans
    assert [o.name for o in annotated_scans(bpy.context, tmpl)] == ["scan_0", "scan_1", "scan_2"]
    # the copy is a template like any: predict with it
    scan = scans[1][0]
    assert bpy.ops.footlandmarks.predict(template=ob.name, target=scan.name,
                                         customize=True, iterations=4) == {'FINISHED'}
    heel = [e for e in scan.children if "distance_to_scan" in e.keys() and e["landmark_id"] == "heel"]
    assert np.linalg.norm(np.array(heel[0].matrix_world.translation[:]) - scans[1][1]["heel"]) < 1.5


def test_calibrate_from_predictions_you_corrected(scene):
    """Predict on each scan, drag the heel where it belongs, calibrate: the predictions as
    corrected are what it learns from."""
    tmpl, scans, other_heel = scene
    for scan, truth in scans:
        assert bpy.ops.footlandmarks.predict(template=tmpl.name, target=scan.name,
                                             customize=True, iterations=4) == {'FINISHED'}
        heel = next(e for e in scan.children if e["landmark_id"] == "heel")
        heel.matrix_world.translation = truth["heel"].tolist()
    bpy.context.view_layer.update()
    _select([s for s, _ in scans], tmpl)
    assert bpy.ops.footlandmarks.calibrate_template(template=tmpl.name) == {'FINISHED'}
    _, lm = _calibrated(tmpl)
    assert np.linalg.norm(lm["heel"] - other_heel) < 0.0015


def test_too_few_annotated_scans_is_a_clear_error(scene):
    tmpl, scans, _ = scene
    annotate(scans[0][0], scans[0][1])
    _select([s for s, _ in scans] + [tmpl], tmpl)
    n = len(bpy.data.objects)
    with pytest.raises(RuntimeError, match="at least two scans with landmarks"):
        bpy.ops.footlandmarks.calibrate_template(template=tmpl.name)
    assert len(bpy.data.objects) == n


def test_adjust_last_operation_draws_the_panels_options():
    """The redo panel's draw(): the template picker and the method's options (the recorder
    checks that each drawn property exists)."""
    layout = _Recorder()
    stand = _Stand(bpy.context.scene.footlandmarks, layout)
    bpy.types.FOOTLANDMARKS_OT_calibrate_template.draw(stand, bpy.context)
    names = [c[1][1] for c in layout.calls if c[0] in ("prop", "prop_search")]
    assert names[0] == "template" and "preset" in names and "side" in names


class _Stand:
    """The operator as draw() sees it: the scene settings carry the same options (and a
    template) as the operator does; layout records."""

    def __init__(self, settings, layout):
        self._settings, self.layout = settings, layout

    def __getattr__(self, name):
        return getattr(self._settings, name)
