"""bpy fixtures for the integration tests: a fresh empty factory scene per test.

BLENDER_USER_RESOURCES points at a temporary folder before bpy is first imported, so no test
reads or writes the user's Blender configuration (./ember sets it too; this covers a plain
`pytest` run).
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

if not os.environ.get("BLENDER_USER_RESOURCES"):
    os.environ["BLENDER_USER_RESOURCES"] = tempfile.mkdtemp(prefix="ember-blender-user-")

# The shared scene builders (scenes_bpy.py) import as a top-level module from this folder.
sys.path.insert(0, str(Path(__file__).resolve().parent))


@pytest.fixture
def bpy_module():
    """The bpy module (tests that need it are skipped where bpy is not installed)."""
    return pytest.importorskip("bpy")


@pytest.fixture
def scene(bpy_module):
    """An empty scene from Blender's factory settings (no objects, no world, EEVEE)."""
    bpy_module.ops.wm.read_factory_settings(use_empty=True)
    yield bpy_module.context.scene
    # Leave the next test (and other test modules) a clean file, whatever this one built.
    bpy_module.ops.wm.read_factory_settings(use_empty=True)


@pytest.fixture
def ember_engine(bpy_module, scene):
    """`scene`, with Ember (this checkout) registered; left registered for the next test."""
    import ember

    if not hasattr(bpy_module.types.Scene, "ember"):
        ember.register()
    return scene


@pytest.fixture(autouse=True, scope="session")
def fresh_world_map_cache(tmp_path_factory):
    """World maps (engine/export/world_bake.py) are cached on disk across renders: the tests
    use a cache of their own run, so no map rendered by an earlier version of the code is
    reused."""
    try:
        from ember.engine.export import world_bake
    except ImportError:  # bpy not installed: nothing bakes
        yield None
        return
    folder = tmp_path_factory.mktemp("world-maps")
    original = world_bake.cache_dir
    world_bake.cache_dir = lambda: folder
    yield folder
    world_bake.cache_dir = original


@pytest.fixture
def captured(monkeypatch) -> dict:
    """After a render: 'film', the film Ember wrote last, and pass name -> (H, W, C) pixels of
    Blender's RenderPass rects with row 0 at the TOP (flipped back from rect order)."""
    out: dict = {}
    from ember.engine import result as result_module

    write = result_module.ResultWriter.write

    def spy(self, film, progressive_only=False):
        write(self, film, progressive_only)
        if progressive_only:
            return
        out["film"] = film
        for spec, render_pass, _ in self.targets:
            flat = np.empty(len(render_pass.rect) * len(spec.channels), np.float32)
            render_pass.rect.foreach_get(flat)
            out[spec.name] = flat.reshape(film.height, film.width, len(spec.channels))[::-1]

    monkeypatch.setattr(result_module.ResultWriter, "write", spy)
    return out
