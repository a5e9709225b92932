"""footlandmarks: anatomical landmarks on 3D foot scans (Blender extension).

The package is importable without Blender: core/ (numpy + scipy), bench and the
batch CLI's file handling never import bpy at module level. Blender-side
modules are imported in register().
"""

_MODULES = ("props", "operators", "calibrate_operator", "panel")


def register():
    import importlib
    for name in _MODULES:
        importlib.import_module(f".{name}", __package__).register()


def unregister():
    import importlib
    for name in reversed(_MODULES):
        importlib.import_module(f".{name}", __package__).unregister()
