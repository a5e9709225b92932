"""Headless Blender fixtures (bpy module, or a real Blender via tests/blender_runner.py).

The extension is staged the way Blender installs it (package folder with its
manifest inside) in a scratch local repository, then enabled, so the code runs
as bl_ext.<repo>.footlandmarks exactly as users get it. Blender's user folder
is a scratch directory: nothing touches the developer's own Blender.
"""
import atexit
import csv
import os
import shutil
import subprocess
import tempfile

import numpy as np
import pytest

_USER = tempfile.mkdtemp(prefix="footlm-blender-user-")
atexit.register(shutil.rmtree, _USER, True)
os.environ.setdefault("BLENDER_USER_RESOURCES", _USER)

bpy = pytest.importorskip("bpy", reason="the bpy module (pip install bpy==5.0.1) is needed")
import addon_utils  # noqa: E402  (bpy must come first)

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
NAMES = ["big_toe_tip", "toe2_tip", "toe3_tip", "toe4_tip", "toe5_tip", "heel", "lateral_extreme",
         "medial_extreme", "lower_heel", "arch1", "arch2", "arch3"]


def stage_extension(dest_root: str) -> str:
    """Copy the package and its manifest into dest_root/footlandmarks (the installed layout)."""
    dst = os.path.join(dest_root, "footlandmarks")
    shutil.copytree(os.path.join(REPO, "footlandmarks"), dst,
                    ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(os.path.join(REPO, "blender_manifest.toml"), dst)
    return dst


@pytest.fixture(scope="session")
def addon():
    root = tempfile.mkdtemp(prefix="footlm-ext-repo-")
    atexit.register(shutil.rmtree, root, True)
    stage_extension(root)
    bpy.ops.preferences.extension_repo_add(name="footlm_tests", type='LOCAL',
                                           use_custom_directory=True, custom_directory=root)
    repo = bpy.context.preferences.extensions.repos[-1]
    mod = f"bl_ext.{repo.module}.footlandmarks"
    assert addon_utils.enable(mod, default_set=True, handle_error=None) is not None
    assert hasattr(bpy.types, "FOOTLANDMARKS_OT_predict")
    yield mod
    addon_utils.disable(mod, default_set=True)


@pytest.fixture(autouse=True)
def empty_scene(addon):
    bpy.ops.wm.read_homefile(use_empty=True)
    yield


@pytest.fixture(scope="session")
def find_template(data_dir):
    from footlandmarks.core.meshio import read_mesh
    d = os.path.join(data_dir, "find_template")
    m = read_mesh(os.path.join(d, "template.obj"))
    with open(os.path.join(d, "keypoints.csv")) as f:
        rows = {r[0]: r[1:] for r in csv.reader(f)}
    ids = [int(i) for i in rows["FIND"]]
    return m.vertices, m.faces, {n: m.vertices[i] for n, i in zip(NAMES, ids)}


@pytest.fixture(scope="session")
def linux_zip(tmp_path_factory):
    """The linux-x64 extension zip, built once per run (build.py, scipy wheels from wheels/)."""
    import sys
    sys.path.insert(0, REPO)
    import build
    zips = build.build(["linux-x64"], str(tmp_path_factory.mktemp("dist")), os.path.join(REPO, "wheels"),
                       str(tmp_path_factory.mktemp("staging")))
    return zips[0]


def clean_user_env(user_dir) -> dict:
    """The environment of a Blender started as a new user would be: its own empty user folder,
    no user site-packages, no PYTHONPATH pointing at this checkout."""
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(user_dir), PYTHONNOUSERSITE="1")
    env.pop("PYTHONPATH", None)
    return env


def readme_install(zip_path, env):
    """The README's headless install line, run with this Blender binary: the finished process."""
    return subprocess.run([blender_binary(), "--command", "extension", "install-file", "-r",
                           "user_default", "-e", zip_path], capture_output=True, text=True, env=env,
                          timeout=300)


def blender_binary() -> str:
    """The Blender executable when the tests run inside a real Blender; "" under the bpy module
    (there sys.executable is the Python that has bpy; in a Blender it is a bare Python)."""
    return bpy.app.binary_path


def make_object(name, V, F=None, location=(0.0, 0.0, 0.0)):
    from footlandmarks import convert
    ob = convert.object_from_numpy(name, V, F, bpy.context.scene.collection)
    ob.location = location
    bpy.context.view_layer.update()
    return ob


def annotate(ob, landmarks):
    """Landmark Empties parented to ob, the way an annotator makes them."""
    from footlandmarks import convert
    return convert.add_landmark_empties(ob, landmarks, bpy.context.scene.collection)


def mesh_bytes(ob):
    """Everything of an object a registration could damage, as comparable arrays."""
    me = ob.data
    co = np.empty(len(me.vertices) * 3, np.float32)
    me.vertices.foreach_get("co", co)
    loops = np.empty(len(me.loops), np.int32)
    me.loops.foreach_get("vertex_index", loops)
    keys = None if me.shape_keys is None else [kb.name for kb in me.shape_keys.key_blocks]
    props = {k: ob[k] for k in ob.keys() if isinstance(ob[k], (int, float, str))}
    return co.tobytes(), loops.tobytes(), tuple(np.array(ob.matrix_world).ravel()), keys, ob.name, \
        tuple(m.name for m in ob.modifiers), props, me.name
