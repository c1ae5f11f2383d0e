"""The built extension zip installs, enables and renders inside bpy, as a user's Blender would.

Builds dist zips with tools/build_extension.py (`./ember build`; the embreex wheels are
downloaded into wheels/ once), then in a fresh process with BLENDER_USER_RESOURCES at a
temporary folder: package_install_files into the user_default repository with
enable_on_install, the bundled embreex wheel's install folder first on sys.path (bpy's venv has
its own embreex, which would hide a broken wheel), and a small scene rendered with the add-on
and denoised (the default) by the Open Image Denoise library the add-on finds in bpy.
"""

from __future__ import annotations

import os
import platform
import subprocess
import sys
import textwrap
import tomllib
from pathlib import Path

import pytest

pytest.importorskip("bpy")

REPO_ROOT = Path(__file__).resolve().parents[2]
PLATFORMS = {("linux", "x86_64"): "linux_x64", ("win32", "AMD64"): "windows_x64"}
PLATFORMS[("darwin", "arm64")] = "macos_arm64"

INSTALL_AND_RENDER = textwrap.dedent(
    """
    import os, sys
    from pathlib import Path
    import bpy
    import numpy as np

    zip_path, out = sys.argv[1], sys.argv[2]
    # Where Blender installs an extension's wheels, put ahead of the venv's own embreex (which
    # would hide a broken wheel). It must exist now: sys.path ignores missing folders for good.
    site = Path(os.environ["BLENDER_USER_RESOURCES"], "extensions", ".local", "lib",
                f"python{sys.version_info[0]}.{sys.version_info[1]}", "site-packages")
    site.mkdir(parents=True)
    sys.path.insert(0, str(site))
    bpy.ops.extensions.package_install_files(
        filepath=zip_path, repo="user_default", enable_on_install=True
    )
    assert "bl_ext.user_default.ember" in bpy.context.preferences.addons
    import embreex
    assert Path(embreex.__file__).is_relative_to(site), embreex.__file__
    engines = [c for c in bpy.types.RenderEngine.__subclasses__()
               if getattr(c, "bl_idname", "") == "EMBER"]
    assert [c.__module__ for c in engines] == ["bl_ext.user_default.ember.engine.render_engine"]
    assert "ember" not in sys.modules  # nothing came from the checkout

    scene = bpy.context.scene  # the startup file: cube, point light, camera, grey world
    scene.render.engine = "EMBER"
    scene.ember.samples = 4
    scene.render.resolution_x = scene.render.resolution_y = 16
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.filepath = out
    bpy.ops.render.render(write_still=True)
    img = bpy.data.images.load(out + ".exr")
    px = np.empty(16 * 16 * img.channels, np.float32)
    img.pixels.foreach_get(px)
    assert np.isfinite(px).all() and px.reshape(-1, img.channels)[:, :3].min() > 0, px.max()
    # Denoise is on by default: Open Image Denoise was found from the installed add-on.
    final = sys.modules["bl_ext.user_default.ember.engine.final"]
    assert final.last_stats["denoised"], final.last_stats
    print("INSTALLED AND RENDERED", px.reshape(-1, img.channels)[:, :3].mean())
    """
)


def platform_zip_name() -> str:
    key = (sys.platform, platform.machine())
    if key not in PLATFORMS:
        pytest.skip(f"Ember ships no extension for {key}")
    with open(REPO_ROOT / "blender_manifest.toml", "rb") as f:
        version = tomllib.load(f)["version"]
    return f"ember-{version}-{PLATFORMS[key]}.zip"


@pytest.fixture(scope="module")
def extension_zip(tmp_path_factory) -> Path:
    out_dir = tmp_path_factory.mktemp("dist")
    build = [sys.executable, "-P", str(REPO_ROOT / "tools" / "build_extension.py")]
    result = subprocess.run(
        [*build, "--output-dir", str(out_dir)], capture_output=True, text=True, timeout=600
    )
    if result.returncode != 0 and "downloading" in result.stdout + result.stderr:
        pytest.skip(f"could not download the embreex wheels: {result.stderr[-500:]}")
    assert result.returncode == 0, result.stdout + result.stderr
    path = out_dir / platform_zip_name()
    assert path.is_file(), sorted(out_dir.iterdir())
    return path


def test_built_zip_installs_enables_and_renders(extension_zip: Path, tmp_path: Path) -> None:
    env = {**os.environ, "BLENDER_USER_RESOURCES": str(tmp_path / "blender-user")}
    result = subprocess.run(
        [sys.executable, "-c", INSTALL_AND_RENDER, str(extension_zip), str(tmp_path / "img")],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
        cwd=tmp_path,
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    assert "INSTALLED AND RENDERED" in result.stdout
