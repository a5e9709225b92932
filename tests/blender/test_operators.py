"""The operators headless: predict on real data, bad contexts, landmark import/export."""
import csv
import json

import numpy as np
import pytest

import bpy
from tests.blender.conftest import annotate, make_object, mesh_bytes
from tests.conftest import load_case

FAST = dict(customize=True, iterations=4)


@pytest.fixture
def scene_with_find(find_template, standard_dir):
    V, F, lm = find_template
    tmpl = make_object("FIND_template", V, F)
    annotate(tmpl, lm)
    m, truth = load_case(standard_dir, "case_007")
    scan = make_object("scan_007", m.vertices, m.faces)
    return tmpl, scan, truth


def predicted_empties(scan):
    return {e["landmark_id"]: np.array(e.matrix_world.translation[:])
            for e in scan.children if "landmark_id" in e.keys()}


def test_predict_on_real_data(scene_with_find):
    tmpl, scan, truth = scene_with_find
    before = (mesh_bytes(tmpl), mesh_bytes(scan))
    tmpl_children = sorted(c.name for c in tmpl.children)
    assert bpy.ops.footlandmarks.predict(template=tmpl.name, target=scan.name) == {'FINISHED'}
    bpy.context.view_layer.update()
    pred = predicted_empties(scan)
    assert set(pred) == set(truth["landmarks"])
    err = np.mean([np.linalg.norm(pred[n] - np.array(p)) for n, p in truth["landmarks"].items()]) * 1000
    assert err < 8.0, f"mean landmark error {err:.1f} mm"
    # the deformed copy, with its shape keys, in a new collection
    fits = [o for o in bpy.data.objects if o.name.startswith("FIND_template_fit")]
    assert len(fits) == 1
    keys = fits[0].data.shape_keys.key_blocks
    assert [k.name for k in keys] == ["Basis", "Registered"] and keys["Registered"].value == 1.0
    col = fits[0].users_collection[0]
    assert col.name.startswith("Landmarks scan_007") and all(e.name in col.objects for e in scan.children)
    for e in scan.children:
        assert e.get("distance_to_scan") is not None and e.get("distance_to_scan") >= 0
        # how unevenly the fit stretched the template there (1 a similarity); a well-fitted foot
        # has none the panel marks
        assert 1.0 <= e.get("distortion") < 2.0 and e.get("distorted") == 0
    assert 0.2 < fits[0]["measure_foot_length"] < 0.32        # metres: an adult foot
    assert fits[0]["footlandmarks_refit"] == ""                # nothing distorted: no refit
    assert fits[0]["footlandmarks_repose"] == ""               # a foot's bending: no other poses
    # user's objects bit-identical; the template keeps exactly its own landmarks
    assert (mesh_bytes(tmpl), mesh_bytes(scan)) == before
    assert sorted(c.name for c in tmpl.children) == tmpl_children


def test_what_was_left_out_is_shown_as_its_own_object(find_template, standard_dir):
    """A scan with 10 cm of leg: the leg is left out of the registration, and the user sees
    which points in a wireframe copy next to the results; the scan itself is untouched and a
    clean scan gets no such object."""
    from footlandmarks.scan_defects import add_leg
    V, F, lm = find_template
    tmpl = make_object("FIND_template", V, F)
    annotate(tmpl, lm)
    m, truth = load_case(standard_dir, "case_004")
    X = add_leg(m.vertices, truth["landmarks"], lm, 0.10)
    scan = make_object("legged", X, m.faces)                 # the leg as loose vertices
    before = mesh_bytes(scan)
    assert bpy.ops.footlandmarks.predict(template=tmpl.name, target=scan.name, **FAST) == {'FINISHED'}
    left = bpy.data.objects.get("legged_left_out")
    assert left is not None and left.users_collection[0].name.startswith("Landmarks legged")
    n_leg = len(X) - len(m.vertices)
    assert 0.7 * n_leg < len(left.data.vertices) == left["footlandmarks_left_out_points"] <= n_leg + 50
    assert mesh_bytes(scan) == before
    clean = make_object("clean", m.vertices, m.faces)
    bpy.ops.footlandmarks.predict(template=tmpl.name, target=clean.name, **FAST)
    assert bpy.data.objects.get("clean_left_out") is None


def test_predict_again_replaces_the_previous_prediction_and_nothing_else(scene_with_find):
    tmpl, scan, _ = scene_with_find
    from footlandmarks import convert
    # the user's own annotation on the scan, and an object of theirs moved into our collection
    mine = convert.add_landmark_empties(scan, {"my_mark": np.zeros(3)}, bpy.context.scene.collection)[0]
    bpy.ops.footlandmarks.predict(template=tmpl.name, target=scan.name, **FAST)
    note = make_object("my_note", np.eye(3))
    bpy.data.collections["Landmarks scan_007"].objects.link(note)
    bpy.context.scene.collection.objects.unlink(note)
    meshes = len(bpy.data.meshes)
    bpy.ops.footlandmarks.predict(template=tmpl.name, target=scan.name, **FAST)      # again
    cols = [c.name for c in bpy.data.collections if c.name.startswith("Landmarks scan_007")]
    assert cols == ["Landmarks scan_007"]                            # one, the new one
    ours = [e for e in scan.children if "distance_to_scan" in e.keys()]
    assert len(ours) == 12 and mine.name in bpy.data.objects and mine.parent == scan
    assert note.name in bpy.context.scene.collection.objects          # kept, moved out
    assert len(bpy.data.meshes) == meshes                             # the old fit's mesh went
    assert len([o for o in bpy.data.objects if o.get("footlandmarks_template")]) == 1
    # off: side by side
    bpy.ops.footlandmarks.predict(template=tmpl.name, target=scan.name, replace=False, **FAST)
    assert len([c for c in bpy.data.collections if c.name.startswith("Landmarks scan_007")]) == 2
    assert len([e for e in scan.children if "distance_to_scan" in e.keys()]) == 24
    # the sub-panel heads each kept prediction with its collection
    bpy.context.view_layer.objects.active = scan
    panel = type("P", (), {"layout": _Recorder()})()
    bpy.types.FOOTLM_PT_landmarks.draw(panel, bpy.context)
    heads = [c[2]["text"] for c in panel.layout.calls
             if c[0] == "label" and c[2].get("icon") == 'OUTLINER_COLLECTION']
    assert heads == ["Landmarks scan_007", "Landmarks scan_007.001", "Scene Collection"]  # 12, 12, mine
    assert len(tmpl.children) == 12
    # the scan renamed: its predictions are still its own (replaced, listed, measured)
    scan.name = "renamed_scan"
    bpy.ops.footlandmarks.predict(template=tmpl.name, target=scan.name, **FAST)
    assert [c.name for c in bpy.data.collections if c.name.startswith("Landmarks ")] == [
        "Landmarks renamed_scan"]
    assert len([e for e in scan.children if "distance_to_scan" in e.keys()]) == 12
    fit = next(o for o in bpy.data.objects if o.get("footlandmarks_template"))
    assert fit["footlandmarks_target"] == "renamed_scan"
    bpy.context.view_layer.objects.active = fit
    panel = type("P", (), {"layout": _Recorder()})()
    bpy.types.FOOTLM_PT_measurements.draw(panel, bpy.context)
    assert panel.layout.calls[0][2]["text"].startswith("renamed_scan: ")
    scan.name = "scan_007"
    bpy.ops.footlandmarks.predict(template=tmpl.name, target=scan.name, replace=False, **FAST)
    # a run that fails removes nothing
    bare = make_object("bare_template", *convert.world_mesh(tmpl))
    with pytest.raises(RuntimeError, match="landmark"):
        bpy.ops.footlandmarks.predict(template=bare.name, target=scan.name, **FAST)
    assert len([e for e in scan.children if "distance_to_scan" in e.keys()]) == 24


def test_predict_from_selection_and_with_object_transforms(find_template, standard_dir):
    V, F, lm = find_template
    tmpl = make_object("tmpl", V, F, location=(1.0, 2.0, 0.0))      # moved template
    annotate(tmpl, {n: p + [1.0, 2.0, 0.0] for n, p in lm.items()})
    m, truth = load_case(standard_dir, "case_008")
    scan = make_object("scan", m.vertices - [0.0, 0.0, 0.5], m.faces, location=(0.0, 0.0, 0.5))
    for o in bpy.context.scene.objects:
        o.select_set(False)
    tmpl.select_set(True)
    scan.select_set(True)
    bpy.context.view_layer.objects.active = scan
    assert bpy.ops.footlandmarks.predict(**FAST) == {'FINISHED'}
    bpy.context.view_layer.update()
    pred = predicted_empties(scan)
    err = np.mean([np.linalg.norm(pred[n] - np.array(p)) for n, p in truth["landmarks"].items()]) * 1000
    assert err < 10.0


def small_tetra_cloud(n=200, seed=0):
    return np.random.default_rng(seed).normal(size=(n, 3)) * [0.1, 0.04, 0.03]


@pytest.mark.parametrize("case, message", [
    ("no_target", "no scan"),
    ("no_template", "no template"),
    ("target_not_mesh", "not a mesh"),
    ("no_landmarks", "has no landmarks"),
    ("empty_mesh", "is empty"),
    ("flat_mesh", "plane"),
    ("same_object", "both the template and the scan"),
    ("missing_name", "no object named"),
    ("landmark_twice", "has 2 Empties for the landmark 'heel' \\(heel, heel.001\\)"),
])
def test_bad_context_raises_clear_error(case, message):
    X = small_tetra_cloud()
    tmpl = make_object("tmpl", X)
    annotate(tmpl, {"heel": X[0], "toe": X[1]})
    make_object("scan", small_tetra_cloud(seed=1))
    kw = dict(template="tmpl", target="scan")
    if case == "no_target":
        kw = {}
        bpy.context.view_layer.objects.active = None
    elif case == "no_template":
        kw = dict(target="scan")
    elif case == "target_not_mesh":
        cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
        bpy.context.scene.collection.objects.link(cam)
        kw["target"] = "cam"
    elif case == "no_landmarks":
        kw["template"] = make_object("bare", X).name
    elif case == "empty_mesh":
        kw["target"] = make_object("empty", np.zeros((0, 3))).name
    elif case == "flat_mesh":
        flat = X.copy()
        flat[:, 2] = 0
        kw["target"] = make_object("flat", flat).name
    elif case == "same_object":
        kw["target"] = "tmpl"
    elif case == "missing_name":
        kw["target"] = "nope"
    elif case == "landmark_twice":      # which of the two would it take?
        annotate(tmpl, {"heel": X[2]})
    before = mesh_bytes(tmpl)
    n_objects = len(bpy.data.objects)
    with pytest.raises(RuntimeError, match=message):
        bpy.ops.footlandmarks.predict(**kw)
    assert mesh_bytes(tmpl) == before and len(bpy.data.objects) == n_objects


def test_import_and_export_landmarks(tmp_path):
    X = small_tetra_cloud()
    ob = make_object("annotate_me", X)
    path = tmp_path / "lm.json"
    path.write_text(json.dumps({"landmarks": {"heel": [0.01, 0.02, 0.03], "big_toe_tip": [0.1, 0, 0]}}))
    bpy.context.view_layer.objects.active = ob
    assert bpy.ops.footlandmarks.import_landmarks(filepath=str(path)) == {'FINISHED'}
    assert sorted(e["landmark_id"] for e in ob.children) == ["big_toe_tip", "heel"]
    with pytest.raises(RuntimeError, match="already has landmarks"):
        bpy.ops.footlandmarks.import_landmarks(filepath=str(path))
    for ext in ("json", "csv"):
        out = tmp_path / f"out.{ext}"
        assert bpy.ops.footlandmarks.export_landmarks(filepath=str(out), object_name=ob.name) == {'FINISHED'}
        from footlandmarks.core.landmarks import read_landmarks
        back = read_landmarks(str(out))
        assert np.allclose(back["heel"], [0.01, 0.02, 0.03], atol=1e-6)
    bad = tmp_path / "bad.csv"
    bad.write_text("heel,1,2\n")
    with pytest.raises(RuntimeError, match="needs name,x,y,z"):
        bpy.ops.footlandmarks.import_landmarks(filepath=str(bad))


def test_landmark_id_falls_back_to_the_empty_name():
    from footlandmarks import convert
    X = small_tetra_cloud()
    ob = make_object("t", X)
    e = bpy.data.objects.new("medial_extreme", None)
    bpy.context.scene.collection.objects.link(e)
    e.parent = ob
    assert list(convert.read_landmarks(ob)) == ["medial_extreme"]


def test_panel_and_settings_registered():
    assert hasattr(bpy.types, "FOOTLM_PT_main") and hasattr(bpy.types, "FOOTLM_PT_landmarks")
    s = bpy.context.scene.footlandmarks
    assert s.preset == 'OURS' and s.side == 'AUTO' and not s.customize
    from footlandmarks.core import Options
    assert s.n_nodes == Options().n_nodes and s.k == Options().k and s.alpha == Options().alpha


def test_panel_settings_reach_the_options():
    """What the panel's toggles say is what the registration gets (props.to_options)."""
    from footlandmarks.props import to_options
    s = bpy.context.scene.footlandmarks
    assert not to_options(s).other_foot and to_options(s).side == "auto"
    s.other_foot, s.side, s.snap = True, 'MIRRORED', True
    try:
        o = to_options(s)
        assert o.other_foot and o.side == "mirrored" and o.snap_landmarks
    finally:
        s.other_foot, s.side, s.snap = False, 'AUTO', False


class _Recorder:
    """A stand-in for UILayout that accepts every call, so draw() runs headless."""

    def __init__(self, calls=None):
        self.calls = [] if calls is None else calls      # shared by nested rows and columns

    def __getattr__(self, name):
        assert name in bpy.types.UILayout.bl_rna.functions, f"UILayout has no {name}()"

        def call(*args, **kwargs):
            self.calls.append((name, args, kwargs))
            # what Blender's UILayout would only print in the sidebar: an unknown property or
            # operator (tests/blender/test_panel_in_window.py sees the real thing)
            if name == "prop":
                assert args[1] in args[0].bl_rna.properties, f"no property {args[1]!r}"
            if name == "operator":
                mod, op = args[0].split(".")
                getattr(getattr(bpy.ops, mod), op).get_rna_type()      # KeyError if unknown
            return _Recorder(self.calls) if name in ("row", "column", "box", "split") else _OpProps()
        return call


class _OpProps:
    def __setattr__(self, name, value):
        object.__setattr__(self, name, value)


def test_panels_draw_without_errors(scene_with_find):
    tmpl, scan, _ = scene_with_find
    s = bpy.context.scene.footlandmarks
    s.template, s.target = tmpl, scan
    bpy.context.view_layer.objects.active = tmpl
    bpy.ops.footlandmarks.predict(template=tmpl.name, target=scan.name, **FAST)
    for active in (tmpl, scan):
        bpy.context.view_layer.objects.active = active
        for cls in (bpy.types.FOOTLM_PT_main, bpy.types.FOOTLM_PT_landmarks,
                    bpy.types.FOOTLM_PT_measurements):
            panel = type("P", (), {"layout": _Recorder()})()
            cls.draw(panel, bpy.context)
            assert panel.layout.calls
    texts = [c[2].get("text", "") for c in panel.layout.calls if c[0] == "label"]
    assert any("foot length" in t for t in texts)
    # a click on a predicted landmark in the viewport: the sub-panels still show its scan's
    # landmarks (that one marked) and measurements
    empty = next(e for e in scan.children if e.get("landmark_id") == "heel")
    bpy.context.view_layer.objects.active = empty
    drawn = {}
    for cls in (bpy.types.FOOTLM_PT_landmarks, bpy.types.FOOTLM_PT_measurements):
        panel = type("P", (), {"layout": _Recorder()})()
        cls.draw(panel, bpy.context)
        drawn[cls.__name__] = [c for c in panel.layout.calls if c[0] in ("label", "operator")]
    labels = drawn["FOOTLM_PT_landmarks"]
    assert labels[0][2]["text"] == scan.name
    names = [c[2]["text"] for c in labels if c[2].get("icon") in ('EMPTY_DATA', 'LAYER_ACTIVE')]
    assert len(names) == 12 and [c[2]["text"] for c in labels if c[2].get("icon") == 'LAYER_ACTIVE'] == ["heel"]
    assert all(c[1][0] == "footlandmarks.select_landmark" for c in labels if c[2].get("icon") == 'EMPTY_DATA')
    # a click on a name in that list selects that Empty alone
    toe = next(e for e in scan.children if e.get("landmark_id") == "toe2_tip")
    assert bpy.ops.footlandmarks.select_landmark(empty=toe.name) == {'FINISHED'}
    assert bpy.context.view_layer.objects.active == toe and list(bpy.context.selected_objects) == [toe]
    with pytest.raises(RuntimeError, match="no landmark Empty 'gone'"):
        bpy.ops.footlandmarks.select_landmark(empty="gone")
    assert any("foot length" == c[2].get("text") for c in drawn["FOOTLM_PT_measurements"])
    # a landmark the fit distorted the template around is marked in the list; one not seen
    # keeps its own mark
    heel = empty
    toe["distorted"], heel["distorted"], heel["in_scan"] = 1, 1, 0

    def icons():
        panel = type("P", (), {"layout": _Recorder()})()
        bpy.types.FOOTLM_PT_landmarks.draw(panel, bpy.context)
        return [c[2].get("icon") for c in panel.layout.calls if c[0] == "label"]
    assert icons().count('ERROR') == 1 and icons().count('HIDE_ON') == 1


def test_panel_pickers_offer_meshes_only(scene_with_find, addon):
    import sys
    tmpl, scan, _ = scene_with_find
    cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
    bpy.context.scene.collection.objects.link(cam)
    props = sys.modules[addon + ".props"]
    assert props._is_mesh(None, tmpl) and not props._is_mesh(None, cam)
    # a script can still assign anything; predict then says what is wrong
    s = bpy.context.scene.footlandmarks
    s.template, s.target = tmpl, cam
    with pytest.raises(RuntimeError, match="not a mesh"):
        bpy.ops.footlandmarks.predict()


def test_predict_with_a_template_collection(scene_with_find):
    tmpl, scan, truth = scene_with_find
    from footlandmarks import convert
    # a second, rougher copy of the template in a "Templates" collection
    col = bpy.data.collections.new("Templates")
    bpy.context.scene.collection.children.link(col)
    V, F = convert.world_mesh(tmpl)
    rng = np.random.default_rng(0)
    rough = convert.object_from_numpy("rough_template", V + rng.normal(scale=0.004, size=V.shape), F, col)
    convert.add_landmark_empties(rough, convert.read_landmarks(tmpl), col)
    assert bpy.ops.footlandmarks.predict(template=tmpl.name, target=scan.name, templates="Templates",
                                         **FAST) == {'FINISHED'}
    new = [e for e in scan.children if "spread" in e.keys()]
    assert len(new) == 12 and all(e["spread"] >= 0 for e in new)
    fit = [o for o in bpy.data.objects if o.get("footlandmarks_target") == scan.name][0]
    assert fit["footlandmarks_template"] == tmpl.name
    assert fit["footlandmarks_fit_quality_FIND_template"] < fit["footlandmarks_fit_quality_rough_template"]
    with pytest.raises(RuntimeError, match="no collection named"):
        bpy.ops.footlandmarks.predict(template=tmpl.name, target=scan.name, templates="nope")
    # the median of two templates is their midpoint: each median Empty lies between the
    # two templates' own predictions
    best = {e["landmark_id"]: np.array(e.matrix_world.translation) for e in new}
    assert bpy.ops.footlandmarks.predict(template=tmpl.name, target=scan.name, templates="Templates",
                                         combine='MEDIAN', replace=False, **FAST) == {'FINISHED'}
    med = {e["landmark_id"]: np.array(e.matrix_world.translation) for e in scan.children
           if "spread" in e.keys() and e not in new}
    assert set(med) == set(best)
    spread = {e["landmark_id"]: e["spread"] for e in new}
    for n in med:
        # two predictions p, q: the median is (p + q) / 2 and spread = |p - q| / 2
        assert np.linalg.norm(med[n] - best[n]) == pytest.approx(spread[n], abs=1e-5)


def test_both_feet_puts_each_foots_landmarks_in_a_collection_of_its_own(template_2k, standard_dir):
    """A scan of two feet (two left feet 15 cm apart) with the panel's Both Feet: from one
    pass, two result collections, 12 Empties each on the scan, each set near its own foot's
    truth; the scan untouched."""
    V, F, lm = template_2k
    tmpl = make_object("tmpl_2k", V, F)
    annotate(tmpl, lm)
    a, ta = load_case(standard_dir, "case_004")
    b, tb = load_case(standard_dir, "case_011")
    shift = a.vertices.mean(0) - b.vertices.mean(0) + [0.15, 0.15, 0.0]
    scan = make_object("pair", np.vstack([a.vertices, b.vertices + shift]))
    before = mesh_bytes(scan)
    assert bpy.ops.footlandmarks.predict(template=tmpl.name, target=scan.name, both_feet=True,
                                         **FAST) == {'FINISHED'}
    bpy.context.view_layer.update()
    cols = sorted(c.name for c in bpy.data.collections if c.name.startswith("Landmarks pair"))
    assert cols == ["Landmarks pair", "Landmarks pair (other foot)"]
    feet = {"a": ta["landmarks"], "b": {k: np.add(v, shift) for k, v in tb["landmarks"].items()}}
    got = []
    for name in cols:
        em = {e["landmark_id"]: np.array(e.matrix_world.translation[:])
              for e in bpy.data.collections[name].objects if "landmark_id" in e.keys()}
        assert len(em) == 12
        err = {k: np.mean([np.linalg.norm(em[n] - np.array(t[n])) for n in t]) * 1000 for k, t in feet.items()}
        got.append(min(err, key=err.get))
        assert min(err.values()) < 6.0, err
    assert sorted(got) == ["a", "b"]                               # one set per foot
    assert len([e for e in scan.children if "landmark_id" in e.keys()]) == 24
    assert mesh_bytes(scan) == before


def test_lengths_are_shown_in_the_scenes_units():
    """The panel's distances and measurements, and the operator's report, read like Blender's
    own fields: metres as cm / mm, a millimetre scene the same, imperial in inches."""
    from footlandmarks.convert import length_text
    scene = bpy.context.scene
    us = scene.unit_settings
    assert length_text(scene, 0.2671, 4) == "26.71 cm"
    assert length_text(scene, 0.000107, 2) == "0.11 mm"
    us.scale_length = 0.001                       # a scene modelled in millimetres
    assert length_text(scene, 267.1, 4) == "26.71 cm"
    us.length_unit = 'MILLIMETERS'                # and shown in them, as the user chose
    assert length_text(scene, 267.1, 4) == "267.1 mm"
    us.scale_length, us.length_unit = 1.0, 'METERS'
    assert length_text(scene, 0.2671, 4) == "26.71 cm"
    us.system = 'IMPERIAL'
    assert length_text(scene, 0.254, 3) == "10\""
    us.system = 'NONE'
    assert length_text(scene, 0.2671, 3) == "0.267"


def test_invoke_without_a_window_runs_at_once(scene_with_find):
    """A script that invokes Predict in background mode (no window to keep live, no modal
    handler that would ever run) gets the whole prediction before the call returns."""
    tmpl, scan, truth = scene_with_find
    assert bpy.ops.footlandmarks.predict('INVOKE_DEFAULT', template=tmpl.name, target=scan.name,
                                         **FAST) == {'FINISHED'}
    assert set(predicted_empties(scan)) == set(truth["landmarks"])


def test_the_panel_shows_a_running_predictions_progress_instead_of_the_button(scene_with_find, addon):
    """While Predict runs in the window (its modal operator holds the input), the panel shows
    the stage and a progress bar where the button was, and the button again once it ends."""
    import sys
    import threading
    tmpl, scan, _ = scene_with_find
    s = bpy.context.scene.footlandmarks
    s.template, s.target = tmpl, scan
    ops, background = sys.modules[addon + ".operators"], sys.modules[addon + ".background"]
    release, reached = threading.Event(), threading.Event()

    def work(progress):
        progress(0.4, "non-rigid fit")
        reached.set()
        release.wait(10)
        progress(0.5, "non-rigid fit")       # the cancel lands here

    job = background.Job(work)
    assert reached.wait(10)
    ops._running.update(job=job)
    try:
        panel = type("P", (), {"layout": _Recorder()})()
        bpy.types.FOOTLM_PT_main.draw(panel, bpy.context)
        bars = [c for c in panel.layout.calls if c[0] == "progress"]
        assert len(bars) == 1 and bars[0][2]["factor"] == 0.4 and "non-rigid fit 40 %" in bars[0][2]["text"]
        assert not [c for c in panel.layout.calls if c[0] == "operator"]
        assert any("Esc to cancel" in c[2].get("text", "") for c in panel.layout.calls if c[0] == "label")
    finally:
        ops._running.update(job=None)
        job.cancel()
        release.set()
    assert job.wait(10) and isinstance(job.error, background.Cancelled)
    panel = type("P", (), {"layout": _Recorder()})()
    bpy.types.FOOTLM_PT_main.draw(panel, bpy.context)
    assert [c[1][0] for c in panel.layout.calls if c[0] == "operator"] == ["footlandmarks.predict"]


def test_export_takes_what_the_panel_shows(scene_with_find, tmp_path):
    """Export with a landmark Empty or the fitted copy active (a click in the viewport) writes
    its scan's landmarks, as the panel lists them. With two predictions kept side by side
    (Replace Previous off) ids repeat: the newest set is written, with a warning, or the set
    of the Empty that is active."""
    from footlandmarks.core.landmarks import read_landmarks
    tmpl, scan, truth = scene_with_find
    bpy.ops.footlandmarks.predict(template=tmpl.name, target=scan.name, **FAST)
    first = predicted_empties(scan)
    fit = next(o for o in bpy.data.objects if o.get("footlandmarks_target") == scan.name)
    out = tmp_path / "lm.json"
    for active in (next(e for e in scan.children if e["landmark_id"] == "heel"), fit, scan):
        bpy.context.view_layer.objects.active = active
        assert bpy.ops.footlandmarks.export_landmarks(filepath=str(out)) == {'FINISHED'}
        got = read_landmarks(str(out))
        assert sorted(got) == sorted(truth["landmarks"])
        assert max(np.linalg.norm(got[n] - first[n]) for n in got) < 1e-6
    # as CSV, with the prediction's diagnostics per landmark (as a batch run writes them)
    csv_out = tmp_path / "lm.csv"
    assert bpy.ops.footlandmarks.export_landmarks(filepath=str(csv_out)) == {'FINISHED'}
    rows = {r["name"]: r for r in csv.DictReader(open(csv_out))}
    assert list(next(iter(rows.values()))) == ["name", "x", "y", "z", "distance_to_scan", "in_scan",
                                               "distortion", "distorted"]
    assert float(rows["heel"]["distortion"]) >= 1.0 and rows["heel"]["in_scan"] in ("0", "1")
    bpy.ops.footlandmarks.predict(template=tmpl.name, target=scan.name, replace=False,
                                  customize=True, iterations=2)
    newer = bpy.data.collections["Landmarks scan_007.001"]
    newest = {e["landmark_id"]: np.array(e.matrix_world.translation[:]) for e in newer.objects
              if e.type == 'EMPTY'}
    assert max(np.linalg.norm(newest[n] - first[n]) for n in first) > 1e-5     # another fit
    bpy.context.view_layer.objects.active = scan
    assert bpy.ops.footlandmarks.export_landmarks(filepath=str(out)) == {'FINISHED'}
    got = read_landmarks(str(out))
    assert sorted(got) == sorted(first) and max(np.linalg.norm(got[n] - newest[n]) for n in got) < 1e-6
    older = next(e for e in bpy.data.collections["Landmarks scan_007"].objects if e.type == 'EMPTY')
    bpy.context.view_layer.objects.active = older
    assert bpy.ops.footlandmarks.export_landmarks(filepath=str(out)) == {'FINISHED'}
    got = read_landmarks(str(out))
    assert max(np.linalg.norm(got[n] - first[n]) for n in got) < 1e-6


def _cube(name, location, scale):
    """A closed cube of side 2 (local), placed and scaled: its surface is known exactly."""
    V = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    F = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    ob = make_object(name, V, F, location=location)
    ob.scale = scale
    bpy.context.view_layer.update()
    return ob


def test_a_mirrored_object_is_read_with_its_faces_outward(addon):
    """An object mirrored by a negative scale (a right foot made from a left one) has its
    winding turned inside out in world space; Blender shows it outward, and world_mesh
    reads it so (the fit's facing test compares the normals' sides)."""
    from footlandmarks import convert
    from footlandmarks.core.winding import outwardness
    for scale in ((0.1, 0.2, 0.05), (-0.1, 0.2, 0.05), (-0.1, -0.2, -0.05)):
        V, F = convert.world_mesh(_cube(f"cube {scale}", (1.0, 2.0, 3.0), scale))
        assert outwardness(V, F) > 0.5


def test_add_landmark_at_the_cursor_annotates_the_surface(addon):
    """Annotating by hand: the 3D cursor near the mesh, a name, Add at Cursor: a landmark
    Empty on the surface point nearest the cursor (in world space, the object moved and
    scaled), parented and tagged like imported ones; the mesh itself untouched."""
    cube = _cube("annotated", (1.0, 2.0, 3.0), (0.1, 0.2, 0.05))     # top face at z = 3.05
    before = mesh_bytes(cube)
    bpy.context.view_layer.objects.active = cube
    bpy.context.scene.cursor.location = (1.03, 2.1, 3.2)
    assert bpy.ops.footlandmarks.add_landmark(name="heel") == {'FINISHED'}
    (e,) = cube.children
    assert e["landmark_id"] == "heel" and e.parent == cube
    assert np.allclose(e.matrix_world.translation[:], (1.03, 2.1, 3.05), atol=1e-5)
    assert mesh_bytes(cube) == before
    bpy.context.scene.cursor.location = (1.0, 2.0, 2.0)
    assert bpy.ops.footlandmarks.add_landmark(name="toe", snap=False) == {'FINISHED'}
    from footlandmarks import convert
    got = convert.read_landmarks(cube)
    assert sorted(got) == ["heel", "toe"] and np.allclose(got["toe"], (1.0, 2.0, 2.0))
    # the same id again: refused, or moved with Replace Existing; never two of one id
    with pytest.raises(RuntimeError, match="already has a landmark 'heel'"):
        bpy.ops.footlandmarks.add_landmark(name="heel")
    bpy.context.scene.cursor.location = (1.0, 2.0, 4.0)
    assert bpy.ops.footlandmarks.add_landmark(name="heel", replace=True) == {'FINISHED'}
    got = convert.read_landmarks(cube)
    assert len(cube.children) == 2 and np.allclose(got["heel"], (1.0, 2.0, 3.05), atol=1e-5)
    # with the new Empty active (just clicked), it still annotates its mesh
    bpy.context.view_layer.objects.active = next(c for c in cube.children if c["landmark_id"] == "toe")
    assert bpy.ops.footlandmarks.add_landmark(name="arch1", snap=False) == {'FINISHED'}
    assert len(cube.children) == 3
    with pytest.raises(RuntimeError, match="type the landmark's name"):
        bpy.ops.footlandmarks.add_landmark(name="  ")
    cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
    bpy.context.scene.collection.objects.link(cam)
    bpy.context.view_layer.objects.active = cam
    with pytest.raises(RuntimeError, match="make the mesh to annotate the active object"):
        bpy.ops.footlandmarks.add_landmark(name="heel")
    cloud = make_object("points_only", np.random.default_rng(0).normal(size=(20, 3)))
    bpy.context.view_layer.objects.active = cloud
    with pytest.raises(RuntimeError, match="no faces to snap to"):
        bpy.ops.footlandmarks.add_landmark(name="heel")
    assert not cloud.children


def test_annotating_a_second_template_offers_the_first_ones_names(addon):
    """The panel's name field offers the ids the other templates have and this one lacks, in
    their order, and moves on to the next after each Add at Cursor."""
    import sys
    props = sys.modules[addon + ".props"]
    first = _cube("first_template", (0, 0, 0), (1, 1, 1))
    annotate(first, {"heel": np.zeros(3), "big_toe_tip": np.ones(3), "arch1": -np.ones(3)})
    second = _cube("second_template", (5, 0, 0), (1, 1, 1))
    bpy.context.view_layer.objects.active = second
    assert props.landmark_suggestions(bpy.context) == ["arch1", "big_toe_tip", "heel"]
    s = bpy.context.scene.footlandmarks
    s.landmark_name = "arch1"
    bpy.context.scene.cursor.location = (5, 0, 2)
    assert bpy.ops.footlandmarks.add_landmark(name=s.landmark_name) == {'FINISHED'}
    assert s.landmark_name == "big_toe_tip"
    assert props._search_names(s, bpy.context, "TOE") == ["big_toe_tip"]
    # the panel draws the field and the button with that name
    panel = type("P", (), {"layout": _Recorder()})()
    bpy.types.FOOTLM_PT_landmarks.draw(panel, bpy.context)
    assert any(c[0] == "prop" and c[1][1] == "landmark_name" for c in panel.layout.calls)
    assert any(c[0] == "operator" and c[1][0] == "footlandmarks.add_landmark" for c in panel.layout.calls)


def test_predict_on_the_selected_scans_one_after_another(scene_with_find, standard_dir):
    """Several scans selected besides the template (the template active, as selected last):
    each gets its own landmarks; one that cannot be registered is reported and skipped, the
    others are kept; what earlier predictions made is never taken for a scan."""
    tmpl, scan, truth = scene_with_find
    m, truth2 = load_case(standard_dir, "case_004")
    scan2 = make_object("scan_004", m.vertices, m.faces)
    broken = make_object("broken_scan", np.zeros((0, 3)))
    bpy.ops.footlandmarks.predict(template=tmpl.name, target=scan.name, **FAST)   # a fit copy
    fit = next(o for o in bpy.data.objects if o.get("footlandmarks_template"))
    fit_name = fit.name
    before = {o.name: mesh_bytes(o) for o in (tmpl, scan, scan2)}
    bpy.context.scene.footlandmarks.template = None
    for o in bpy.context.view_layer.objects:
        o.select_set(o in (scan, scan2, broken, fit, tmpl))
    bpy.context.view_layer.objects.active = tmpl
    panel = type("P", (), {"layout": _Recorder()})()
    bpy.types.FOOTLM_PT_main.draw(panel, bpy.context)
    assert not [c for c in panel.layout.calls if "Selected Scans" in c[2].get("text", "")]  # no template picked
    bpy.context.scene.footlandmarks.template = tmpl
    bpy.types.FOOTLM_PT_main.draw(panel, bpy.context)
    assert [c[2]["text"] for c in panel.layout.calls if "Selected Scans" in c[2].get("text", "")] == [
        "Predict on 3 Selected Scans"]                       # scans 004, 007 and the broken one
    bpy.context.scene.footlandmarks.template = None          # the active mesh is the template
    assert bpy.ops.footlandmarks.predict(selected_scans=True, **FAST) == {'FINISHED'}
    for ob, t in ((scan, truth), (scan2, truth2)):
        pred = predicted_empties(ob)
        assert set(pred) == set(t["landmarks"])
        err = np.mean([np.linalg.norm(pred[n] - np.array(p)) for n, p in t["landmarks"].items()]) * 1000
        assert err < 8.0, (ob.name, err)
    assert not broken.children
    assert not [c for c in bpy.data.collections if c.name.startswith(f"Landmarks {fit_name}")]
    assert {o.name: mesh_bytes(o) for o in (tmpl, scan, scan2)} == before
    assert len([c for c in bpy.data.collections if c.name.startswith("Landmarks scan_007")]) == 1  # replaced
    # all of them failing is an error, as one scan failing is
    for o in bpy.context.view_layer.objects:
        o.select_set(o in (broken, tmpl))
    with pytest.raises(RuntimeError, match="broken_scan.*empty"):
        bpy.ops.footlandmarks.predict(selected_scans=True, **FAST)
    for o in bpy.context.view_layer.objects:
        o.select_set(o == tmpl)
    with pytest.raises(RuntimeError, match="no scans selected"):
        bpy.ops.footlandmarks.predict(selected_scans=True, **FAST)
