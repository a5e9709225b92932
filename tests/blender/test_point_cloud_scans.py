"""Point cloud objects (Blender 4.5+) as scans: a scanner's points imported as a Point Cloud, or a
mesh turned into points by its modifiers, get landmarks as a mesh scan does."""
import numpy as np
import pytest

import bpy
from tests.blender.conftest import annotate, make_object, mesh_bytes
from tests.conftest import load_case

FAST = dict(customize=True, iterations=4)


def make_point_cloud(name, X, location=(0.0, 0.0, 0.0), scale=(1.0, 1.0, 1.0)):
    """A Point Cloud object at X (local coordinates), the way a user gets one (a mesh converted;
    bpy cannot size a point cloud's data from Python). Skips where Blender has no point cloud
    conversion (before 4.5)."""
    ob = make_object(name, X)
    for o in bpy.context.selected_objects:
        o.select_set(False)
    ob.select_set(True)
    bpy.context.view_layer.objects.active = ob
    try:
        bpy.ops.object.convert(target='POINTCLOUD')
    except TypeError:            # the enum lacks POINTCLOUD
        pytest.skip(f"Blender {bpy.app.version_string} cannot make point cloud objects")
    ob = bpy.context.view_layer.objects.active
    assert ob.type == 'POINTCLOUD' and len(ob.data.points) == len(X)
    ob.name = name
    ob.location, ob.scale = location, scale
    bpy.context.view_layer.update()
    return ob


def cloud_bytes(ob):
    """What a registration could damage on a point cloud object, comparably."""
    co = np.empty(len(ob.data.points) * 3, np.float32)
    ob.data.attributes["position"].data.foreach_get("vector", co)
    props = {k: ob[k] for k in ob.keys() if isinstance(ob[k], (int, float, str))}
    return co.tobytes(), tuple(np.array(ob.matrix_world).ravel()), ob.name, ob.data.name, \
        tuple(m.name for m in ob.modifiers), props, sorted(ob.data.attributes.keys())


def ours(scan):
    return {e["landmark_id"]: np.array(e.matrix_world.translation[:])
            for e in scan.children if "distance_to_scan" in e.keys()}


def error_mm(pred, truth, offset=0.0):
    return 1000 * np.mean([np.linalg.norm(pred[n] - (np.array(p) + offset))
                           for n, p in truth["landmarks"].items()])


@pytest.fixture
def template(find_template):
    V, F, lm = find_template
    tmpl = make_object("FIND_template", V, F)
    annotate(tmpl, lm)
    return tmpl


def test_a_point_cloud_object_is_a_scan(template, standard_dir, addon):
    """Picked in the panel, predicted on, in world space (moved and scaled), the cloud untouched;
    its landmarks are the cloud's (a click on one shows the cloud's list)."""
    import sys
    from footlandmarks import convert
    m, truth = load_case(standard_dir, "case_000")         # a point cloud case
    offset = np.array([0.3, -0.2, 0.1])
    # stored in half-size local coordinates, scaled back by the object: the world positions
    # are the case's, moved by offset
    scan = make_point_cloud("cloud_000", m.vertices / 2, location=offset, scale=(2.0, 2.0, 2.0))
    props = sys.modules[addon + ".props"]
    assert props._is_scan(None, scan) and not props._is_mesh(None, scan)
    s = bpy.context.scene.footlandmarks
    s.template, s.target = template, scan
    before, tmpl_before = cloud_bytes(scan), mesh_bytes(template)
    assert bpy.ops.footlandmarks.predict(**FAST) == {'FINISHED'}
    bpy.context.view_layer.update()
    pred = ours(scan)
    assert set(pred) == set(truth["landmarks"])
    assert error_mm(pred, truth, offset) < 8.0
    assert cloud_bytes(scan) == before and mesh_bytes(template) == tmpl_before
    e = next(iter(scan.children))
    assert convert.landmark_owner(e) == scan
    fit = [o for o in bpy.data.objects if o.get("footlandmarks_template")]
    assert len(fit) == 1 and fit[0][convert.SCAN_REF] == scan
    # again: the earlier prediction on the cloud is replaced, not added to
    assert bpy.ops.footlandmarks.predict(**FAST) == {'FINISHED'}
    assert len(ours(scan)) == 12


def test_selected_scans_take_point_clouds_and_meshes(template, standard_dir):
    m0, t0 = load_case(standard_dir, "case_000")
    m1, t1 = load_case(standard_dir, "case_001")
    cloud = make_point_cloud("cloud_000", m0.vertices)
    mesh = make_object("mesh_001", m1.vertices, m1.faces)
    for o in bpy.context.selected_objects:
        o.select_set(False)
    for o in (cloud, mesh, template):
        o.select_set(True)
    bpy.context.view_layer.objects.active = template
    assert bpy.ops.footlandmarks.predict(selected_scans=True, **FAST) == {'FINISHED'}
    assert error_mm(ours(cloud), t0) < 8.0 and error_mm(ours(mesh), t1) < 8.0


def test_a_mesh_its_modifiers_turn_into_points(template, standard_dir):
    """Geometry Nodes' Mesh to Points on a scan mesh: registered on the points the modifier
    outputs (what the viewport shows), the same landmarks as on those points as a mesh."""
    if not hasattr(bpy.types.Object, "evaluated_geometry"):
        pytest.skip(f"Blender {bpy.app.version_string} cannot read a modifier's points")
    m, truth = load_case(standard_dir, "case_000")
    points = make_object("points", m.vertices)
    as_gn = make_object("gn_points", m.vertices)
    ng = bpy.data.node_groups.new("to points", 'GeometryNodeTree')
    ng.interface.new_socket("Geometry", in_out='INPUT', socket_type='NodeSocketGeometry')
    ng.interface.new_socket("Geometry", in_out='OUTPUT', socket_type='NodeSocketGeometry')
    inp, out = ng.nodes.new('NodeGroupInput'), ng.nodes.new('NodeGroupOutput')
    m2p = ng.nodes.new('GeometryNodeMeshToPoints')
    ng.links.new(inp.outputs[0], m2p.inputs[0])
    ng.links.new(m2p.outputs[0], out.inputs[0])
    as_gn.modifiers.new("to points", 'NODES').node_group = ng
    before = mesh_bytes(as_gn)
    for scan in (points, as_gn):
        assert bpy.ops.footlandmarks.predict(template=template.name, target=scan.name,
                                             **FAST) == {'FINISHED'}
    a, b = ours(points), ours(as_gn)
    assert max(np.linalg.norm(a[n] - b[n]) for n in a) < 1e-9
    assert error_mm(b, truth) < 8.0
    assert mesh_bytes(as_gn) == before


def test_an_empty_point_cloud_is_named_as_one(template):
    pc = bpy.data.objects.new("no_points", bpy.data.pointclouds.new("no_points"))
    bpy.context.scene.collection.objects.link(pc)
    n_objects = len(bpy.data.objects)
    with pytest.raises(RuntimeError, match="point cloud 'no_points' is empty: it has no points"):
        bpy.ops.footlandmarks.predict(template=template.name, target=pc.name)
    assert len(bpy.data.objects) == n_objects


def test_a_point_cloud_is_no_template(template, standard_dir):
    m, _ = load_case(standard_dir, "case_000")
    cloud = make_point_cloud("cloud", m.vertices)
    with pytest.raises(RuntimeError, match="template 'cloud' is a point cloud, not a mesh"):
        bpy.ops.footlandmarks.predict(template=cloud.name, target=template.name)


def test_a_mesh_its_modifiers_empty_is_named_as_such(template):
    """Modifiers that leave nothing (here a Geometry Nodes group whose output is unconnected):
    the message says the modifiers did it, not that the mesh is empty."""
    scan = make_object("emptied", np.random.default_rng(0).normal(size=(300, 3)) * 0.05)
    ng = bpy.data.node_groups.new("nothing", 'GeometryNodeTree')
    ng.interface.new_socket("Geometry", in_out='OUTPUT', socket_type='NodeSocketGeometry')
    ng.nodes.new('NodeGroupOutput')
    scan.modifiers.new("nothing", 'NODES').node_group = ng
    with pytest.raises(RuntimeError, match="'emptied' has no vertices after its modifiers"):
        bpy.ops.footlandmarks.predict(template=template.name, target=scan.name)
