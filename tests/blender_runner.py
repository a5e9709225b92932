"""Run the test suite inside a real Blender (pytest must be importable by Blender's Python):

    blender -b --factory-startup --python-exit-code 1 --python tests/blender_runner.py -- tests -q

With the bpy module the same tests run with plain `python -m pytest`.
"""
import os
import sys

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)
args = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else ["tests"]
import pytest  # noqa: E402

code = pytest.main(["--rootdir", REPO, *args])
sys.exit(int(code))
