#!/usr/bin/env python3
"""Build the installable Blender extension: dist/footlandmarks-<version>-<platform>.zip

    python build.py                         # all four platforms
    python build.py --platform linux-x64    # one (repeatable)

Per platform it downloads unmodified scipy wheels from PyPI for Blender's two
Pythons (3.11: Blender 4.2-5.0, 3.13: Blender 5.1+), never numpy (Blender
bundles it), stages the package with a manifest that lists exactly those
wheels, builds the zip with Blender's own extension tool (blender_ext.py from
the installed bpy wheel, run with this Python, no Blender needed), and
validates the manifest and the zip with it. Any failure stops the build with a
non-zero exit.

scipy 1.15.3 is pinned: it declares numpy >=1.23.5,<2.5 and has cp311 and cp313
wheels, so it runs on Blender 4.2 (numpy 1.24), 4.5/5.0 (1.26) and 5.1+ (2.x).
"""
from __future__ import annotations

import argparse
import glob
import importlib.util
import os
import re
import shutil
import subprocess
import sys
import tomllib

HERE = os.path.dirname(os.path.abspath(__file__))
SCIPY = "1.15.3"
PYTHONS = ("3.11", "3.13")
PLATFORMS = {                     # Blender platform -> the PyPI platform tag scipy 1.15.3 uses
    "linux-x64": "manylinux_2_17_x86_64",
    "windows-x64": "win_amd64",
    "macos-arm64": "macosx_14_0_arm64",
    "macos-x64": "macosx_10_13_x86_64",
}


class BuildError(Exception):
    pass


def blender_ext_tool() -> tuple[str, str | None]:
    """Paths of blender_ext.py and Blender's tags.py: from the Blender this runs inside (the
    package test under a real Blender), else from the installed bpy wheel, found without
    importing it (importing bpy costs a second)."""
    if "bpy" in sys.modules:
        roots = [sys.modules["bpy"].utils.system_resource('SCRIPTS')]
    else:
        spec = importlib.util.find_spec("bpy")
        if spec is None or not spec.submodule_search_locations:
            raise BuildError("the bpy module is not installed here (pip install bpy==5.0.1); "
                             "build.py uses Blender's own extension tool from it")
        roots = [s for root in spec.submodule_search_locations
                 for s in sorted(glob.glob(os.path.join(root, "*", "scripts")))]
    for scripts in roots:
        tool = os.path.join(scripts, "addons_core", "bl_pkg", "cli", "blender_ext.py")
        if os.path.isfile(tool):
            tags = os.path.join(scripts, "modules", "_bpy_internal", "extensions", "tags.py")
            return tool, (tags if os.path.isfile(tags) else None)
    raise BuildError(f"Blender's extension tool (addons_core/bl_pkg/cli/blender_ext.py) not found "
                     f"under {', '.join(roots) or 'the bpy package'}")


def run(cmd: list[str], what: str) -> str:
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        raise BuildError(f"{what} failed (exit {p.returncode}):\n{p.stdout}{p.stderr}")
    return p.stdout


def download_wheels(platform: str, cache: str) -> list[str]:
    os.makedirs(cache, exist_ok=True)
    tag = PLATFORMS[platform]
    out = []
    for py in PYTHONS:
        cp = "cp" + py.replace(".", "")
        pattern = os.path.join(cache, f"scipy-{SCIPY}-{cp}-{cp}-*{tag}*.whl")
        if not glob.glob(pattern):
            run([sys.executable, "-m", "pip", "download", f"scipy=={SCIPY}", "--no-deps",
                 "--only-binary=:all:", "--python-version", py, "--platform", tag, "-d", cache,
                 "--quiet"], f"downloading scipy {SCIPY} for Python {py} on {platform}")
        found = glob.glob(pattern)
        if not found:
            raise BuildError(f"no scipy {SCIPY} wheel for Python {py} on {platform} ({tag})")
        out.append(found[0])
    return out


def manifest_for(platform: str, wheel_names: list[str]) -> str:
    """The repository's manifest with this platform and its wheels filled in."""
    with open(os.path.join(HERE, "blender_manifest.toml"), encoding="utf-8") as f:
        text = f.read()
    wheels = "wheels = [\n" + "".join(f'  "./wheels/{w}",\n' for w in wheel_names) + "]"
    text, n1 = re.subn(r"(?m)^wheels\s*=\s*\[[^\]]*\]", wheels, text)
    text, n2 = re.subn(r"(?m)^platforms\s*=\s*\[[^\]]*\]", f'platforms = ["{platform}"]', text)
    if n1 != 1 or n2 != 1:
        raise BuildError("blender_manifest.toml must have one 'wheels = [...]' and one 'platforms = [...]' line")
    return text


def stage(platform: str, wheels: list[str], staging: str) -> str:
    src = os.path.join(staging, platform, "footlandmarks")
    if os.path.exists(src):
        shutil.rmtree(src)
    shutil.copytree(os.path.join(HERE, "footlandmarks"), src,
                    ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    os.makedirs(os.path.join(src, "wheels"))
    for w in wheels:
        shutil.copy(w, os.path.join(src, "wheels"))
    with open(os.path.join(src, "blender_manifest.toml"), "w", encoding="utf-8") as f:
        f.write(manifest_for(platform, [os.path.basename(w) for w in wheels]))
    return src


def build(platforms: list[str], out_dir: str, cache: str, staging: str) -> list[str]:
    tool, tags = blender_ext_tool()
    tag_args = ["--valid-tags", tags] if tags else []
    with open(os.path.join(HERE, "blender_manifest.toml"), "rb") as f:
        manifest = tomllib.load(f)
    version = manifest["version"]
    os.makedirs(out_dir, exist_ok=True)
    built = []
    for p in platforms:
        wheels = download_wheels(p, cache)
        src = stage(p, wheels, staging)
        run([sys.executable, tool, "validate", src, *tag_args], f"validating the {p} manifest")
        zip_path = os.path.join(out_dir, f"{manifest['id']}-{version}-{p}.zip")
        if os.path.exists(zip_path):
            os.remove(zip_path)
        run([sys.executable, tool, "build", "--source-dir", src, "--output-filepath", zip_path,
             *tag_args], f"building the {p} zip")
        run([sys.executable, tool, "validate", zip_path, *tag_args], f"validating {zip_path}")
        size = os.path.getsize(zip_path) / 2 ** 20
        print(f"built and validated {os.path.relpath(zip_path)} ({size:.0f} MiB)")
        built.append(zip_path)
    return built


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--platform", action="append", choices=sorted(PLATFORMS),
                    help="build for this platform only (repeatable; default: all)")
    ap.add_argument("--out", default=os.path.join(HERE, "dist"))
    ap.add_argument("--wheels", default=os.path.join(HERE, "wheels"), help="wheel download cache")
    ap.add_argument("--staging", default=os.path.join(HERE, "build"))
    a = ap.parse_args(argv)
    try:
        build(a.platform or list(PLATFORMS), a.out, a.wheels, a.staging)
    except BuildError as e:
        print(f"build.py: error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
