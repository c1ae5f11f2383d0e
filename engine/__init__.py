"""The bpy side of Ember: the RenderEngine, its properties and panels, and the scene export.

Import order, lowest first: kernel < properties < export < result/throttle/memory/distributed <
final, viewport_session < viewport_draw < viewport < render_engine < ui. viewport_session (the
viewport's background thread) imports nothing from Blender. `register()` registers the classes
of properties, render_engine and ui in that order and `unregister()` removes them in reverse.
"""

from __future__ import annotations

from . import properties, render_engine, ui

_MODULES = (properties, render_engine, ui)


def register() -> None:
    for module in _MODULES:
        module.register()


def unregister() -> None:
    for module in reversed(_MODULES):
        module.unregister()
    from . import distributed

    distributed.close_all()  # the cluster connections renders made, and local clusters
