"""bpy <-> numpy: world-space meshes, landmark Empties, shape keys.

Thin and Blender-only; everything numerical lives in core/. Buffers passed to
foreach_get/foreach_set are flat float32/int32 (the fast path; a (n, 3) array
is read as n values). matrix_world is refreshed with view_layer.update()
before it is read, since objects created in the same script carry a stale one.
"""

import time

import bpy
import numpy as np
from mathutils import Matrix, Vector

LANDMARK_ID = "landmark_id"


# ----------------------------------------------------------------------------- meshes

# what a scan may be: a mesh (faces or loose vertices) or a point cloud object (Blender 5.x
# makes them; 4.2 and 4.3 cannot)
SCAN_TYPES = ('MESH', 'POINTCLOUD')


def is_scan_type(ob) -> bool:
    return ob is not None and ob.type in SCAN_TYPES


def _positions(data) -> np.ndarray:
    """A mesh's or point cloud's "position" attribute as a flat float32 buffer."""
    n = len(data.attributes["position"].data) if "position" in data.attributes else 0
    co = np.empty(n * 3, dtype=np.float32)
    if n:
        data.attributes["position"].data.foreach_get("vector", co)
    return co


def _evaluated_points(ob_eval) -> np.ndarray:
    """The point cloud an object's modifiers output (Geometry Nodes' Mesh to Points), where
    this Blender can say (evaluated_geometry: 5.x, not 4.2 or 4.3); else nothing."""
    if not hasattr(ob_eval, "evaluated_geometry"):
        return np.empty(0, dtype=np.float32)
    geometry = ob_eval.evaluated_geometry()     # held: its point cloud goes with it
    pc = geometry.pointcloud
    return _positions(pc) if pc is not None else np.empty(0, dtype=np.float32)


def world_mesh(obj, depsgraph=None) -> tuple[np.ndarray, np.ndarray | None]:
    """Evaluated vertices in world space (modifiers, shape keys, transforms applied) and triangles.

    A point cloud object gives its points and no faces, as does a mesh whose modifiers turn it
    into points. Reads the evaluated copy only; the user's object and data are untouched.
    """
    depsgraph = depsgraph or bpy.context.evaluated_depsgraph_get()
    ob_eval = obj.evaluated_get(depsgraph)
    tris = np.empty(0, dtype=np.int32)
    if obj.type == 'POINTCLOUD':
        co = _positions(ob_eval.data)
    else:
        me = ob_eval.to_mesh()
        try:
            co = _positions(me)
            me.calc_loop_triangles()
            tris = np.empty(len(me.loop_triangles) * 3, dtype=np.int32)
            if len(tris):
                me.loop_triangles.foreach_get("vertices", tris)
        finally:
            ob_eval.to_mesh_clear()
    if not len(co):                        # nothing as itself: the points its modifiers make
        co = _evaluated_points(ob_eval)
    M = np.array(ob_eval.matrix_world, dtype=np.float64)
    V = co.reshape(-1, 3).astype(np.float64) @ M[:3, :3].T + M[:3, 3]
    F = tris.reshape(-1, 3).astype(np.int64) if len(tris) else None
    if F is not None and np.linalg.det(M[:3, :3]) < 0:
        # a negative scale (a mirrored object) turns the winding inside out in world space;
        # Blender shows such an object's normals flipped back, and so do we
        F = F[:, ::-1].copy()
    return V, F


def mesh_from_numpy(name: str, verts: np.ndarray, tris: np.ndarray | None):
    """A new mesh datablock from (n, 3) vertices and (m, 3) triangles (or a point cloud)."""
    verts = np.ascontiguousarray(verts, dtype=np.float32)
    me = bpy.data.meshes.new(name)
    if len(verts) == 0:
        return me                       # an empty mesh has no position attribute yet
    me.vertices.add(len(verts))
    me.attributes["position"].data.foreach_set("vector", verts.ravel())
    if tris is not None and len(tris):
        tris = np.ascontiguousarray(tris, dtype=np.int32)
        me.loops.add(tris.size)
        me.polygons.add(len(tris))
        me.loops.foreach_set("vertex_index", tris.ravel())
        me.polygons.foreach_set("loop_start", np.arange(0, tris.size, 3, dtype=np.int32))
    me.update(calc_edges=True)
    return me


def object_from_numpy(name: str, verts, tris, collection):
    ob = bpy.data.objects.new(name, mesh_from_numpy(name, verts, tris))
    collection.objects.link(ob)
    return ob


# ----------------------------------------------------------------------------- landmarks

def landmark_empties(obj) -> list:
    """Empties parented to obj that are landmarks: those with a landmark_id, else all child Empties."""
    children = [c for c in obj.children if c.type == 'EMPTY']
    tagged = [c for c in children if LANDMARK_ID in c.keys()]
    return sorted(tagged or children, key=lambda e: e.name)


def landmark_name(empty) -> str:
    """The landmark's id: its landmark_id property, falling back to the Empty's name."""
    v = empty.get(LANDMARK_ID)
    return str(v) if v not in (None, "") else empty.name


def read_landmarks(obj, empties=None) -> dict:
    """{landmark id: world position} for obj's landmark Empties (or the given ones)."""
    bpy.context.view_layer.update()
    out = {}
    for e in landmark_empties(obj) if empties is None else empties:
        out[landmark_name(e)] = np.array(e.matrix_world.translation[:], dtype=np.float64)
    return out


def duplicate_ids(empties) -> dict:
    """{landmark id: [Empty names]} for the ids more than one of empties carries."""
    by_id = {}
    for e in empties:
        by_id.setdefault(landmark_name(e), []).append(e.name)
    return {k: v for k, v in by_id.items() if len(v) > 1}


def landmark_owner(ob):
    """The mesh whose landmarks a click on ob means: a landmark Empty's parent, a fitted copy's
    scan (a click on either in the viewport is about that scan's landmarks), else ob itself."""
    if ob.type == 'EMPTY' and is_scan_type(ob.parent):
        return ob.parent
    if ob.get("footlandmarks_template") is not None:
        if SCAN_REF in ob.keys():
            return ob[SCAN_REF] or ob         # None: the scan was deleted
        return bpy.data.objects.get(str(ob.get("footlandmarks_target")), ob)
    return ob


# on our collections and fitted copies: the scan they were made for, as a reference (it
# follows a rename; deleting the scan clears it); footlandmarks_target keeps its name
SCAN_REF = "footlandmarks_scan"


def made_for(idblock, scan) -> bool:
    """Whether our collection or fitted copy was made for scan (files from before the
    reference: by the scan's name)."""
    if SCAN_REF in idblock.keys():
        return idblock[SCAN_REF] == scan
    return idblock.get("footlandmarks_target") == scan.name


def collection_of(empty) -> str:
    return empty.users_collection[0].name if empty.users_collection else ""


def one_set(empties, active=None):
    """Of Empties where ids repeat (predictions kept side by side, Replace Previous off), one
    set: the active Empty's collection's, else the newest prediction's. Returns (the Empties,
    the collection's name or None where nothing repeats)."""
    if not duplicate_ids(empties):
        return list(empties), None
    groups = {}
    for e in empties:
        groups.setdefault(collection_of(e), []).append(e)
    if active is not None and active in empties:
        name = collection_of(active)
    else:         # the newest; older files without the time: by name (.001 after)
        name = max(groups, key=lambda n: (made_time(bpy.data.collections.get(n)), n))
    return groups[name], name


def made_time(collection) -> float:
    """When new_collection made it (0 for any other collection, or None)."""
    return float(collection.get("footlandmarks_made", 0.0)) if collection is not None else 0.0


def add_landmark_empties(parent, landmarks: dict, collection, size: float | None = None,
                         extra: dict | None = None) -> list:
    """One Empty per landmark at its world position, parented to parent, tagged with landmark_id.

    extra: {property name: {landmark id: value}} written as custom properties.
    """
    bpy.context.view_layer.update()
    if size is None:
        size = _display_size(landmarks)
    out = []
    for name, p in landmarks.items():
        e = bpy.data.objects.new(name, None)
        e.empty_display_type = 'SPHERE'
        e.empty_display_size = size
        collection.objects.link(e)
        if parent is not None:
            e.parent = parent
            e.matrix_parent_inverse = parent.matrix_world.inverted()
        e.matrix_world = Matrix.Translation(Vector([float(v) for v in p]))
        e[LANDMARK_ID] = name
        for prop, values in (extra or {}).items():
            if name in values and values[name] is not None:
                e[prop] = values[name]
        out.append(e)
    bpy.context.view_layer.update()
    return out


def _display_size(landmarks: dict) -> float:
    """About 1.5% of the landmark spread: 4 mm on a 26 cm foot, whatever the units."""
    P = np.array(list(landmarks.values()), dtype=float).reshape(-1, 3)
    span = float(np.linalg.norm(P.max(0) - P.min(0))) if len(P) > 1 else 0.0
    return max(span * 0.015, 1e-6) if span > 0 else 0.005


# ----------------------------------------------------------------------------- shape keys

def add_fit_object(name: str, basis_world: np.ndarray, fitted_world: np.ndarray, tris, collection):
    """A new mesh object with shape keys 'Basis' (the template) and 'Registered' (the fit, value 1)."""
    ob = object_from_numpy(name, basis_world, tris, collection)
    ob.shape_key_add(name="Basis", from_mix=False)
    kb = ob.shape_key_add(name="Registered", from_mix=False)
    kb.data.foreach_set("co", np.ascontiguousarray(fitted_world, np.float32).ravel())
    kb.value = 1.0
    ob.data.update()
    return ob


def new_collection(base_name: str, parent_collection=None):
    """A new collection (Blender makes the name unique), linked under parent or the scene."""
    col = bpy.data.collections.new(base_name)
    (parent_collection or bpy.context.scene.collection).children.link(col)
    col["footlandmarks_made"] = time.time()      # which prediction is the newest (made_time)
    return col


# a scene's Length unit that is kept as chosen; any other (metres, the default) reads better
# adaptive (cm for a foot, mm or um for a distance to the scan)
_FIXED_UNITS = {'MILLIMETERS': (1e-3, "mm"), 'CENTIMETERS': (1e-2, "cm"), 'INCHES': (0.0254, "\"")}


def length_text(scene, value: float, precision: int = 3) -> str:
    """A length in the scene's units ("26.7 cm", "0.11 mm", '10.5"'; precision: significant
    digits): the raw number of metres (0.0001071) is unreadable in a narrow sidebar."""
    us = scene.unit_settings
    if us.system == 'NONE':
        return f"{value:.{precision}g}"
    metres = value * us.scale_length
    if us.length_unit in _FIXED_UNITS:
        factor, symbol = _FIXED_UNITS[us.length_unit]
        space = "" if symbol == '"' else " "          # 10" as Blender writes inches
        return f"{metres / factor:.{precision}g}{space}{symbol}"
    return bpy.utils.units.to_string(us.system, 'LENGTH', metres, precision=precision)
