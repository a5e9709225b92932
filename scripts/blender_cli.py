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

try:
    cli = importlib.import_module(pkg + ".__main__")
except ImportError as e:  # Blender would print the traceback and still exit 0
    what = "scipy" if (e.name or "").startswith("scipy") else "footlandmarks"
    print(f"error: {what} cannot be imported in this Blender ({e}). Install the extension zip "
          "(Edit > Preferences > Get Extensions > Install from Disk, or blender --command "
          "extension install-file -r user_default -e <zip>) and enable it, or run this script "
          "from a footlandmarks checkout with scipy importable by Blender's Python.",
          file=sys.stderr)
    sys.stderr.flush()
    import shutil         # as exit_now does: Blender's session folder, then no shutdown
    if "bpy" in sys.modules and "blender_" in sys.modules["bpy"].app.tempdir:
        shutil.rmtree(sys.modules["bpy"].app.tempdir, ignore_errors=True)
    os._exit(2)
# exit_now: flush and leave without the interpreter's shutdown, where the bpy modules 4.2 and
# 4.5 crash or hang once an add-on registered property callbacks; in a real Blender (Debian's
# 4.3.2, .ci/py313-blenders) the exit codes 0 / 1 / 2 come through it, checked by the batch tests
try:
    code = cli.main(argv)
except SystemExit as e:   # argparse: --help, a usage error
    code = e.code if isinstance(e.code, int) else (0 if e.code is None else 2)
except Exception:         # a bug: its traceback, and a failing exit code (Blender's would be 0)
    import traceback
    traceback.print_exc()
    code = 1
cli.exit_now(code)
