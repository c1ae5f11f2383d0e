"""Ember's kernel: a numpy + Embree wavefront path tracer with NEE, BSDF sampling and MIS.

Blender-free by design (never imports bpy): the engine hands it a `Scene` and `RenderSettings`
and gets a `Film` back.
"""

from .film import Film, FilmLayout
from .render import Renderer, render
from .scene import (
    MATERIAL_DIFFUSE,
    MATERIAL_MIRROR,
    AreaLights,
    Camera,
    Environment,
    Materials,
    Mesh,
    PointLights,
    Scene,
    SceneError,
    SunLights,
)
from .settings import RenderSettings
from .tiles import TiledRender

__all__ = [
    "MATERIAL_DIFFUSE",
    "MATERIAL_MIRROR",
    "AreaLights",
    "Camera",
    "Environment",
    "Film",
    "FilmLayout",
    "Materials",
    "Mesh",
    "PointLights",
    "Renderer",
    "RenderSettings",
    "Scene",
    "SceneError",
    "SunLights",
    "TiledRender",
    "render",
]
