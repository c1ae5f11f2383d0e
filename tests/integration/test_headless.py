"""The headless command (tools/render.py) and `./ember render`, each in a fresh process.

A .blend saved to disk by examples/cornell_box.py is rendered as `blender -b FILE -f N` would
render it: output path and format from the file unless -o / -F are given, Blender's naming
rules (// = the file's folder, # = frame digits). The image written must be the scene's: its
mean colour agrees with a direct kernel render of the same scene within noise.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from render_bpy import load_pixels  # noqa: E402

from ember.examples import cornell_box  # noqa: E402
from ember.kernel import RenderSettings, render, scenes  # noqa: E402
from ember.tools import render as headless  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parents[2]
RENDER = REPO_ROOT / "tools" / "render.py"
SIZE, SPP = 16, 8


def run(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, *args], capture_output=True, text=True, timeout=300, cwd=cwd
    )


@pytest.fixture(scope="module")
def blend(tmp_path_factory) -> Path:
    """The Cornell box saved with its own output settings: EXR to //out/frame_####."""
    path = tmp_path_factory.mktemp("headless") / "cornell.blend"
    cornell_box.build(resolution=SIZE, samples=SPP)
    scene = bpy.context.scene
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.filepath = "//out/frame_####"
    bpy.ops.wm.save_as_mainfile(filepath=str(path), check_existing=False)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return path


def assert_is_the_cornell_box(image: np.ndarray) -> None:
    assert image.shape[:2] == (SIZE, SIZE) and np.isfinite(image).all()
    film = render(scenes.cornell_box(resolution=SIZE), RenderSettings(samples=SPP, seed=3))
    sigma = np.sqrt(2 * film.variance().sum(axis=(0, 1))) / SIZE**2
    z = (image[..., :3].mean(axis=(0, 1)) - film.mean().mean(axis=(0, 1))) / sigma
    assert np.all(np.abs(z) < 4.5), z


def test_renders_a_saved_blend_with_the_files_output_settings(blend: Path) -> None:
    out = run(str(RENDER), str(blend), "-f", "2")
    assert out.returncode == 0, out.stdout + out.stderr
    written = blend.parent / "out" / "frame_0002.exr"
    assert written.is_file(), out.stdout
    assert f"render: frame 2 -> {written}" in out.stdout
    assert_is_the_cornell_box(load_pixels(written))


def test_output_and_format_options_override_the_file(blend: Path, tmp_path: Path) -> None:
    out = run(str(RENDER), str(blend), "-f", "7", "-o", str(tmp_path / "img_##"), "-F", "PNG")
    assert out.returncode == 0, out.stdout + out.stderr
    written = tmp_path / "img_07.png"
    assert written.is_file(), sorted(tmp_path.iterdir())
    image = load_pixels(written)
    assert image.shape == (SIZE, SIZE, 4) and image[..., :3].max() > 0


def test_animation_range(blend: Path, tmp_path: Path) -> None:
    args = ["-a", "-s", "3", "-e", "4", "-o", str(tmp_path / "a_"), "-F", "OPEN_EXR_MULTILAYER"]
    out = run(str(RENDER), str(blend), *args)
    assert out.returncode == 0, out.stdout + out.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_0003.exr", "a_0004.exr"]
    assert b"ViewLayer.Combined.R" in (tmp_path / "a_0003.exr").read_bytes()  # multilayer


def test_render_error_exits_with_status_1(tmp_path: Path) -> None:
    cornell_box.build(resolution=8, samples=1)
    bpy.context.scene.camera.data.clip_start = 5.0  # beyond clip_end: nothing can render
    bpy.context.scene.camera.data.clip_end = 1.0
    path = tmp_path / "broken.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path), check_existing=False)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    out = run(str(RENDER), str(path), "-f", "1", "-o", str(tmp_path / "x"))
    assert out.returncode == 1, out.stdout + out.stderr
    assert "clip range" in out.stderr


def test_a_missing_blend_is_one_line_not_a_traceback(tmp_path: Path) -> None:
    missing = tmp_path / "nothing.blend"
    out = run(str(RENDER), str(missing), "-f", "1")
    assert out.returncode == headless.EXIT_USAGE, out.stdout + out.stderr
    assert out.stderr.splitlines() == [f"render: cannot open {missing}: no such file"]


@pytest.fixture
def user_error(blend: Path, scene, capsys, monkeypatch):
    """Runs the command in this process and returns its one line on stderr. Every case must
    stop before rendering (render_frame fails the test if reached); the `scene` fixture
    restores a factory file afterwards."""

    def never_render(*args):
        raise AssertionError("rendered although the command line was wrong")

    monkeypatch.setattr(headless, "render_frame", never_render)

    def run_main(*args: str, file: Path = blend) -> str:
        capsys.readouterr()
        status = headless.main([str(file), *args])
        err = capsys.readouterr().err.splitlines()
        assert status == headless.EXIT_USAGE and len(err) == 1, (status, err)
        assert err[0].startswith("render: ")
        return err[0]

    return run_main


def test_bad_frame_range_is_one_line(user_error) -> None:
    line = user_error("-a", "-s", "10", "-e", "5")
    assert line == "render: no frames to render: start frame 10 is after end frame 5"
    assert "frame step 0 must be 1 or more (-j)" in user_error("-a", "-j", "0")


def test_unwritable_output_is_found_before_rendering(user_error, tmp_path: Path) -> None:
    (tmp_path / "a_file").write_text("")
    line = user_error("-f", "1", "-o", str(tmp_path / "a_file" / "frame_"))
    assert line.endswith(f"{tmp_path / 'a_file'} is a file, not a folder"), line
    (tmp_path / "frame_0001.png").mkdir()
    line = user_error("-f", "1", "-o", str(tmp_path / "frame_"), "-F", "PNG")
    assert line.endswith("frame_0001.png: it is a folder"), line


def test_unknown_scene_engine_format_and_samples_are_one_line(user_error, tmp_path: Path) -> None:
    assert user_error("-S", "Nope").endswith("no scene 'Nope' in the file (its scenes: 'Scene')")
    engines = user_error("-E", "NOPE")
    assert "unknown render engine (-E) 'NOPE'" in engines and "EMBER" in engines
    assert "OPEN_EXR_MULTILAYER" in user_error("-F", "NOPE")
    assert user_error("--samples", "0").endswith("--samples 0 must be 1 or more")
    text = tmp_path / "notes.blend"
    text.write_text("not a blend file")
    assert user_error("-f", "1", file=text).startswith(f"render: cannot open {text}: ")


def test_ember_render_default_writes_the_png(tmp_path: Path) -> None:
    """What `./ember render` runs (python -m ember.examples.render_default)."""
    png = tmp_path / "cornell.png"
    args = ["-m", "ember.examples.render_default", "--samples", str(SPP)]
    out = run(*args, "--resolution", str(SIZE), "--out", str(png), cwd=tmp_path)
    assert out.returncode == 0, out.stdout + out.stderr
    image = load_pixels(png)
    assert image.shape == (SIZE, SIZE, 4) and image[..., :3].max() > 0.1
