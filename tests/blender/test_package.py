"""The built extension zip: validated by Blender's tool, installed into a clean Blender, used.

The install runs in a fresh process whose import system refuses scipy from
anywhere but the extension's own wheel folder, so the test fails if the zip's
wheels are missing, broken or not picked up (a venv scipy would otherwise hide it).
"""
import atexit
import os
import shutil
import subprocess
import sys
import tempfile

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, REPO)
import build  # noqa: E402
from tests.blender.conftest import blender_binary, clean_user_env, readme_install  # noqa: E402

INSTALL_AND_RUN = r'''
import importlib.abc, importlib.machinery, json, os, sys
class OnlyExtensionScipy(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name != "scipy":
            return None
        dirs = [p for p in sys.path if os.sep + ".local" + os.sep in p and "extensions" in p]
        spec = importlib.machinery.PathFinder.find_spec(name, dirs)
        if spec is None:
            raise ImportError("scipy may only come from the extension's wheels; searched " + repr(dirs))
        return spec
sys.meta_path.insert(0, OnlyExtensionScipy())
import bpy, numpy as np
zip_path, tmpl_path, lm_path, case_path = (sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv
                                             else sys.argv[1:])[:4]
bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default", enable_on_install=True)
mod = "bl_ext.user_default.footlandmarks"
assert mod in bpy.context.preferences.addons, "extension not enabled after install"
import scipy
assert os.sep + ".local" + os.sep in scipy.__file__, scipy.__file__
ext = sys.modules[mod]
from importlib import import_module
meshio = import_module(mod + ".core.meshio")
convert = import_module(mod + ".convert")
t = meshio.read_mesh(tmpl_path); c = meshio.read_mesh(case_path)
lm = json.load(open(lm_path))["landmarks"]
col = bpy.context.scene.collection
tmpl = convert.object_from_numpy("tmpl", t.vertices, t.faces, col)
convert.add_landmark_empties(tmpl, {k: np.array(v) for k, v in lm.items()}, col)
scan = convert.object_from_numpy("scan", c.vertices, c.faces, col)
res = bpy.ops.footlandmarks.predict(template="tmpl", target="scan", customize=True, iterations=3)
assert res == {"FINISHED"}, res
n = len([e for e in scan.children if "landmark_id" in e.keys()])
print("PACKAGE_OK", n, scipy.__version__, scipy.__file__)
'''


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="installs the linux-x64 zip")
def test_zip_installs_into_clean_blender_and_runs(linux_zip, standard_dir):
    assert os.path.basename(linux_zip) == "footlandmarks-0.1.0-linux-x64.zip"
    import zipfile
    names = zipfile.ZipFile(linux_zip).namelist()
    assert any(n.startswith("wheels/scipy-1.15.3-cp311") for n in names)
    assert any(n.startswith("wheels/scipy-1.15.3-cp313") for n in names)
    assert not any("numpy" in n for n in names)
    assert "blender_manifest.toml" in names and "__init__.py" in names
    assert not any("__pycache__" in n for n in names)
    user = tempfile.mkdtemp(prefix="footlm-clean-user-")
    atexit.register(shutil.rmtree, user, True)
    env = clean_user_env(user)
    src = os.path.join(standard_dir, "source")
    # a fresh Blender process: this one's Python (bpy module) or, inside a real Blender, the binary
    fresh = ([blender_binary(), "-b", "--factory-startup", "--python-exit-code", "1",
              "--python-expr", INSTALL_AND_RUN, "--"] if blender_binary()
             else [sys.executable, "-c", INSTALL_AND_RUN])
    p = subprocess.run([*fresh, linux_zip,
                        os.path.join(src, "template_2k.ply"), os.path.join(src, "template_landmarks.json"),
                        os.path.join(standard_dir, "cases", "case_001.ply")],
                       capture_output=True, text=True, env=env, cwd=user, timeout=600)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    line = [ln for ln in p.stdout.splitlines() if ln.startswith("PACKAGE_OK")][0]
    assert line.split()[1] == "12" and line.split()[2] == "1.15.3"
    assert user in line


def test_validation_failure_stops_the_build(tmp_path, monkeypatch):
    """A manifest Blender's validator rejects must fail build.py loudly, not produce a zip."""
    bad = tmp_path / "repo"
    (bad / "footlandmarks").mkdir(parents=True)
    (bad / "footlandmarks" / "__init__.py").write_text("def register(): pass\ndef unregister(): pass\n")
    with open(os.path.join(REPO, "blender_manifest.toml")) as f:
        text = f.read().replace('tagline = "Predict anatomical landmarks on 3D foot scans"',
                                'tagline = "Predict landmarks."')
    (bad / "blender_manifest.toml").write_text(text)
    monkeypatch.setattr(build, "HERE", str(bad))
    monkeypatch.setattr(build, "download_wheels", lambda p, c: [])
    with pytest.raises(build.BuildError, match="tagline"):
        build.build(["linux-x64"], str(tmp_path / "dist"), str(tmp_path / "w"), str(tmp_path / "s"))
    assert not list((tmp_path / "dist").glob("*.zip"))


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="installs the linux-x64 zip")
@pytest.mark.skipif(not blender_binary(), reason="the `blender --command` install line needs a "
                    "Blender binary (runs under .ci/py313-blenders)")
def test_readme_install_line_then_batch_uses_the_installed_extension(linux_zip, standard_dir, tmp_path):
    """The README's headless path in a real Blender: `blender --command extension install-file
    -r user_default -e <zip>`, then `blender -b --python scripts/blender_cli.py -- batch ...`.
    blender_cli.py runs here from a folder of its own, without this checkout beside it: before
    the install it must say so (exit 2), after it a result proves the installed extension (and
    its scipy wheel) did the work."""
    env = clean_user_env(tmp_path / "user")
    alone = tmp_path / "cli"
    alone.mkdir()
    shutil.copy(os.path.join(REPO, "scripts", "blender_cli.py"), alone)
    cli = [blender_binary(), "-b", "--python", str(alone / "blender_cli.py"), "--"]
    # before the install: a clear error and exit 2 (Blender itself exits 0 after a traceback)
    p = subprocess.run([*cli, "demo"], capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300)
    assert p.returncode == 2 and "footlandmarks cannot be imported in this Blender" in p.stderr, p.stderr
    assert "Traceback" not in p.stderr
    p = readme_install(linux_zip, env)
    assert p.returncode == 0 and 'Installed "footlandmarks"' in p.stdout, p.stdout + p.stderr
    scans = tmp_path / "scans"
    scans.mkdir()
    shutil.copy(os.path.join(standard_dir, "cases", "case_003.ply"), scans)
    src = os.path.join(standard_dir, "source")
    p = subprocess.run([*cli, "batch", "--template", os.path.join(src, "template_2k.ply"), "--landmarks",
                        os.path.join(src, "template_landmarks.json"), "--scans", str(scans),
                        "--out", str(tmp_path / "out")],
                       capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    assert "Traceback" not in p.stdout + p.stderr
    assert (tmp_path / "out" / "case_003.landmarks.json").is_file()
