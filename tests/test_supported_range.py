"""The Blender range the manifest claims is the range CI runs the tests on.

requirements-dev.txt pins the newest bpy we test, requirements-blender-min.txt the oldest,
and .ci/run runs the suite in both; the manifest's blender_version_min must be that oldest
pin, so raising or lowering one without the other fails here, not on a user's Blender.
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
    oldest, newest = _pins("requirements-blender-min.txt"), _pins("requirements-dev.txt")
    assert oldest["bpy"] == manifest["blender_version_min"]
    assert _version(oldest["bpy"]) < _version(newest["bpy"])
    if "blender_version_max" in manifest:                       # exclusive
        assert _version(newest["bpy"]) < _version(manifest["blender_version_max"])
    # the scipy the zip ships (build.SCIPY) is the one tested at both ends
    import build
    assert oldest["scipy"] == newest["scipy"] == build.SCIPY


def test_ci_runs_the_suite_on_both_ends():
    with open(os.path.join(REPO, ".ci", "run")) as f:
        script = f.read()
    assert "-r requirements-dev.txt" in script and "-r requirements-blender-min.txt" in script
    assert script.count("-m pytest") >= 2
    # and once more inside a real Blender binary, through the README's runner line
    assert "\n.ci/real-blender" in script
    with open(os.path.join(REPO, ".ci", "real-blender")) as f:
        assert "--python tests/blender_runner.py" in f.read()
