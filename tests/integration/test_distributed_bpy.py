"""tools/render.py with `--scheduler local:2` writes what it writes without: a still's EXR to
float32 precision (its samples are added up in another order), an animation's files byte for
byte (each frame is rendered whole by one worker, with one process's batches). Each run is a
fresh process, as a user's would be, starting its own two-worker cluster.

Oracle: the same command without --scheduler. Control: another seed changes the still.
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

REPO_ROOT = Path(__file__).resolve().parents[2]
RENDER = REPO_ROOT / "tools" / "render.py"
SIZE, SPP = 24, 12


def run(*args: str) -> subprocess.CompletedProcess:
    out = subprocess.run(
        [sys.executable, str(RENDER), *args], capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stdout + out.stderr
    return out


@pytest.fixture(scope="module")
def blend(tmp_path_factory) -> Path:
    """The small-light Cornell box, float EXR, frames 1-3 each with its own seed (Animated
    Seed) and a brighter light each frame, no metadata stamps (the render time would differ)."""
    path = tmp_path_factory.mktemp("distributed") / "cornell.blend"
    import ember

    if not hasattr(bpy.types.Scene, "ember"):
        ember.register()
    scene = cornell_box.build(light="small", resolution=SIZE, samples=SPP)
    scene.ember.use_animated_seed = True
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
    for name in dir(scene.render):
        if name.startswith("use_stamp"):
            setattr(scene.render, name, False)
    light = next(m for m in bpy.data.materials if "Emission" in m.node_tree.nodes)
    strength = light.node_tree.nodes["Emission"].inputs["Strength"]
    for frame, value in ((1, 1.0), (3, 3.0)):
        strength.default_value = value
        strength.keyframe_insert("default_value", frame=frame)
    scene.frame_start, scene.frame_end = 1, 3
    bpy.ops.wm.save_as_mainfile(filepath=str(path), check_existing=False)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return path


def ulps(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance of float32 values in units in the last place."""
    ia, ib = (x.astype(np.float32).view(np.int32).astype(np.int64) for x in (a, b))
    return np.abs(ia - ib)


def test_a_still_on_local_2_equals_the_one_process_exr(blend: Path, tmp_path: Path) -> None:
    alone = run(str(blend), "-f", "2", "-o", str(tmp_path / "alone_"))
    cluster = run(str(blend), "-f", "2", "-o", str(tmp_path / "cluster_"), "--scheduler", "local:2")
    assert "frame 2" in alone.stdout and "frame 2" in cluster.stdout
    a = load_pixels(tmp_path / "alone_0002.exr")
    b = load_pixels(tmp_path / "cluster_0002.exr")
    assert a.shape == (SIZE, SIZE, 4) and a[..., :3].max() > 0
    assert ulps(a, b).max() <= 1  # float32 output precision
    # Control: frame 3 has another seed (and light); its image is told apart.
    other = run(str(blend), "-f", "3", "-o", str(tmp_path / "other_"))
    assert "frame 3" in other.stdout
    assert ulps(a, load_pixels(tmp_path / "other_0003.exr")).max() > 1000


def test_an_animation_on_local_2_writes_the_same_files(blend: Path, tmp_path: Path) -> None:
    run(str(blend), "-a", "-o", str(tmp_path / "alone" / "f_"))
    out = run(str(blend), "-a", "-o", str(tmp_path / "cluster" / "f_"), "--scheduler", "local:2")
    names = ["f_0001.exr", "f_0002.exr", "f_0003.exr"]
    assert sorted(p.name for p in (tmp_path / "alone").iterdir()) == names
    assert sorted(p.name for p in (tmp_path / "cluster").iterdir()) == names
    for name in names:
        alone, cluster = (tmp_path / d / name for d in ("alone", "cluster"))
        assert cluster.read_bytes() == alone.read_bytes(), name
    assert out.stdout.count("render: frame") == 3
