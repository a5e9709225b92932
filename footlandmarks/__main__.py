"""python -m footlandmarks batch|demo (needs Blender: the bpy module, or blender -b; see README)
and calibrate (no Blender)."""
from __future__ import annotations

import argparse
import os
import sys

from .core.errors import FootLandmarksError
from .core.options import Options, parse_option_pairs


def _options(a) -> Options:
    opts = Options.preset(a.preset)
    changes = {}
    for name in ("n_nodes", "k", "alpha", "iterations", "seed"):
        v = getattr(a, name)
        if v is not None:
            changes[name] = v
    if a.snap:
        changes["snap_landmarks"] = True
    if a.side:
        changes["side"] = a.side
    if a.template_side:
        changes["template_side"] = a.template_side
    changes.update(parse_option_pairs(a.set))       # any option, after the named flags
    return opts.replace(**changes).validate()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m footlandmarks",
                                 description="Anatomical landmarks on 3D foot scans")
    sub = ap.add_subparsers(dest="command", required=True)
    common = argparse.ArgumentParser(add_help=False)
    g = common.add_argument_group("registration options")
    g.add_argument("--preset", choices=["ours", "paper"], default="ours")
    g.add_argument("--nodes", dest="n_nodes", type=int)
    g.add_argument("--k", type=int, help="nodes blended per vertex")
    g.add_argument("--alpha", type=float)
    g.add_argument("--iterations", type=int, help="ICP iterations per stiffness stage")
    g.add_argument("--seed", type=int)
    g.add_argument("--snap", action="store_true", help="project landmarks onto the scan surface")
    g.add_argument("--side", choices=["auto", "same", "mirrored"],
                   help="left/right: detect (default), same as the template, or mirrored")
    g.add_argument("--template-side", choices=["left", "right"],
                   help="the template's side, so the scan's side is reported as left/right")
    g.add_argument("--set", action="append", default=[], metavar="OPTION=VALUE",
                   help="any registration option (core/options.py), e.g. --set max_scan_points=None; "
                        "repeatable")
    b = sub.add_parser("batch", parents=[common], help="landmarks for every scan in a folder")
    b.add_argument("--template", required=True, action="append",
                   help=".blend with an annotated template, or PLY/OBJ/STL; repeat for several "
                        "mesh-file templates (the best fit per scan is kept)")
    b.add_argument("--landmarks", action="append", default=[],
                   help="landmarks of a mesh-file template (JSON or CSV), one per --template")
    b.add_argument("--template-object", help="which mesh in the .blend is the template")
    b.add_argument("--all-templates", action="store_true",
                   help="use every annotated mesh in the .blend as a template")
    b.add_argument("--combine", choices=["best", "median"], default="best",
                   help="with several templates: the best fit's landmarks, or the per-landmark median")
    b.add_argument("--scans", required=True, help="folder of PLY/OBJ/STL scans (XYZ text for point clouds)")
    b.add_argument("--out", required=True, help="output folder")
    b.add_argument("--blend", action="store_true", help="also save results.blend with everything")
    b.add_argument("--both-feet", action="store_true",
                   help="a scan holding two feet gives both: <scan>.landmarks.* for the template's "
                        "side, <scan>.other_foot.landmarks.* for the other")
    c = sub.add_parser("calibrate", parents=[common],
                       help="move a template's landmarks to where annotated scans say they are "
                            "(no Blender needed)")
    c.add_argument("--template", required=True, help="template mesh (PLY/OBJ/STL)")
    c.add_argument("--landmarks", required=True, help="the template's landmarks (JSON or CSV)")
    c.add_argument("--scans", required=True,
                   help="folder of annotated scans: each scan's landmarks in <scan>.json, "
                        "<scan>.landmarks.json or <scan>.csv beside it")
    c.add_argument("--out", required=True, help="the calibrated landmark file to write (JSON)")
    d = sub.add_parser("demo", parents=[common], help="the whole pipeline on the shared sample data")
    d.add_argument("--out", default="out/demo")
    a = ap.parse_args(argv)
    if a.command == "calibrate":
        from .calibrate import main_calibrate
        try:
            opts = _options(a)
        except FootLandmarksError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        return main_calibrate(a, opts)
    from .batch import BatchError, run_batch, run_demo
    try:
        opts = _options(a)
        if a.command == "batch":
            failed = run_batch(a.template, a.landmarks, a.scans, a.out, opts, a.blend, a.template_object,
                               a.all_templates, combine=a.combine, both_feet=a.both_feet)
            return 1 if failed else 0
        return run_demo(a.out, opts)
    except (BatchError, FootLandmarksError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


def _purge_session_tempdir() -> None:
    """Remove this Blender session's own temporary folder (bpy.app.tempdir, "blender_XXXXXX"
    under the system's or the preferences' temporary folder), as Blender's own exit does and
    os._exit skips: without it every batch run left an empty folder in /tmp."""
    try:
        import bpy
        folder = os.path.normpath(bpy.app.tempdir)
    except (ImportError, AttributeError, TypeError, ValueError):
        return
    if os.path.basename(folder).startswith("blender_") and os.path.isdir(folder):
        import shutil
        shutil.rmtree(folder, ignore_errors=True)


def exit_now(code: int) -> None:
    """Exit with `code`. Under the bpy module, skip the interpreter's shutdown: there the
    bpy 4.2 LTS module (4.2.0, 4.2.13, 4.2.23 checked) segfaults and 4.5.17 hangs once any
    add-on has registered a property callback (poll, update, dynamic enum items), so a
    finished batch reported exit code 139 instead of 0/1/2, or never returned. Our files
    are closed by then; Blender's session folder is removed first, as its own exit would."""
    if "bpy" in sys.modules:
        _purge_session_tempdir()
        sys.stdout.flush()
        sys.stderr.flush()
        try:                               # Blender's own C-level prints ("Info: Saved ...")
            import ctypes
            ctypes.CDLL(None).fflush(None)
        except (OSError, AttributeError, TypeError):     # no C library handle (Windows)
            pass
        os._exit(code)
    sys.exit(code)


if __name__ == "__main__":
    exit_now(main())
