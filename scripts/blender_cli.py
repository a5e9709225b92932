"""Run the footlandmarks command line inside a real Blender:

    blender -b --python scripts/blender_cli.py -- batch --template T.blend --scans DIR --out OUT
    blender -b --python scripts/blender_cli.py -- demo

Uses the installed extension when it is enabled in that Blender (its scipy
wheels come with it); otherwise the package beside this script, which then
needs scipy importable in Blender's Python.
"""
import os
import sys

argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
pkg = None
try:
    import addon_utils
    import bpy
    bpy.ops.wm.read_userpref()
    for mod in list(bpy.context.preferences.addons.keys()):
        if mod.endswith(".footlandmarks"):
            addon_utils.enable(mod, default_set=False)
            pkg = mod
            break
except Exception:         # no preferences or no extension: fall back to the repository copy
    pkg = None
if pkg is None:
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    pkg = "footlandmarks"
import importlib

cli = importlib.import_module(pkg + ".__main__")
# exit_now: flush and leave without the interpreter's shutdown, where the bpy modules 4.2 and
# 4.5 crash or hang once an add-on registered property callbacks; in a real Blender (Debian's
# 4.3.2, .ci/py313-blenders) the exit codes 0 / 1 / 2 come through it, checked by the batch tests
cli.exit_now(cli.main(argv))
