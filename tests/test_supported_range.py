"""The Blender range the manifest claims is the range CI runs the tests on.

requirements-blender-min.txt pins the oldest bpy we test, requirements-blender-lts.txt the 4.5 LTS
in between (its Blender-side tests), requirements-dev.txt the newest on
Python 3.11 and requirements-blender-newest.txt the newest of all (Python 3.13, run by
.ci/py313-blenders with a real Blender binary); .ci/run runs the suite on each. The manifest's
blender_version_min must be that oldest pin, so raising or lowering one without the other fails
here, not on a user's Blender.
"""
import os
import re
import tomllib

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _pins(name):
    pins = {}
    with open(os.path.join(REPO, name)) as f:
        for line in f:
            m = re.match(r"\s*([A-Za-z0-9_.-]+)\s*==\s*([^\s#;]+)", line)
            if m:
                pins[m.group(1).lower()] = m.group(2)
    return pins


def _version(text):
    return tuple(int(x) for x in text.split("."))


def test_manifest_minimum_is_the_oldest_blender_ci_tests():
    with open(os.path.join(REPO, "blender_manifest.toml"), "rb") as f:
        manifest = tomllib.load(f)
    oldest, dev = _pins("requirements-blender-min.txt"), _pins("requirements-dev.txt")
    newest = _pins("requirements-blender-newest.txt")
    lts = _pins("requirements-blender-lts.txt")
    assert oldest["bpy"] == manifest["blender_version_min"]
    assert _version(oldest["bpy"]) < _version(lts["bpy"]) < _version(dev["bpy"]) < _version(newest["bpy"])
    if "blender_version_max" in manifest:                       # exclusive
        assert _version(newest["bpy"]) < _version(manifest["blender_version_max"])
    # the scipy the zip ships (build.SCIPY) is the one tested everywhere
    import build
    assert oldest["scipy"] == lts["scipy"] == dev["scipy"] == newest["scipy"] == build.SCIPY


def test_ci_runs_the_suite_on_both_ends():
    with open(os.path.join(REPO, ".ci", "run")) as f:
        script = f.read()
    assert "-r requirements-dev.txt" in script and "-r requirements-blender-min.txt" in script
    assert script.count("-m pytest") >= 3
    assert "-r requirements-blender-lts.txt" in script          # the LTS in between
    # and on Python 3.13: inside a real Blender binary, through the README's runner line, and
    # on the newest bpy module
    assert "\n.ci/py313-blenders" in script
    with open(os.path.join(REPO, ".ci", "py313-blenders")) as f:
        py313 = f.read()
    assert "--python tests/blender_runner.py" in py313 and "NEWEST=requirements-blender-newest.txt" in py313
