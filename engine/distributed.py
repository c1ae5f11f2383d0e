"""Final renders on a Dask cluster (Performance > Distributed, `scene.ember.scheduler`).

One connection per scheduler address for the whole Blender session: a `local:N` cluster takes
seconds to start, and its workers keep the kernel loaded between renders. Frames of an
animation can be submitted ahead (`FrameQueue`, used by tools/render.py -a): each frame is
exported here, as for any render, and sent whole to one worker; Blender's own render of that
frame then only writes the worker's films, so Blender names and writes the files as always.
Exporting on the client (not on workers with bpy): the depsgraph, the .blend and its linked
files exist here; workers need only numpy, embreex and the kernel, which ships with each task.
"""

from __future__ import annotations

import atexit
from dataclasses import dataclass, field

from ..kernel.distributed import Cluster, ClusterError, connect, submit_frame
from ..kernel.film import FilmLayout
from ..kernel.scene import Scene
from ..kernel.settings import RenderSettings

# What a Blender user installs into Blender's own Python (README, "Rendering on a cluster").
INSTALL_HINT = (
    "distributed rendering needs Dask in Blender's Python: run Blender's python with "
    "`-m pip install dask==2026.11.0 distributed==2026.11.0` (README: Rendering on a cluster)"
)

_clusters: dict[str, Cluster] = {}


def cluster_for(address: str) -> Cluster:
    """The session's connection to `address` (made on first use); ClusterError if it cannot
    be made, or if Dask is not installed."""
    try:
        import distributed  # noqa: F401 - only to say what is missing
    except ImportError:
        raise ClusterError(INSTALL_HINT) from None
    cluster = _clusters.get(address)
    if cluster is not None and cluster.client.status != "running":
        close(address)
        cluster = None
    if cluster is None:
        cluster = _clusters[address] = connect(address)
    return cluster


def close(address: str) -> None:
    cluster = _clusters.pop(address, None)
    if cluster is not None:
        cluster.close()


def close_all() -> None:
    """Close every connection (and the local clusters started): at exit and unregister()."""
    for address in list(_clusters):
        close(address)


atexit.register(close_all)


@dataclass
class PendingFrame:
    """A frame rendered whole on the cluster, waiting for Blender's render of it to write it."""

    future: object
    scene: Scene  # as exported: the tiles' cameras are its camera cropped
    settings: RenderSettings
    layout: FilmLayout
    origin: tuple[int, int]


@dataclass
class FrameQueue:
    """Frames submitted ahead, by (scene, view layer, frame). While `submitting`, a render
    exports its frame, submits it and merges a black result (nothing is written)."""

    submitting: bool = False
    frames: dict = field(default_factory=dict)

    def submit(self, key, cluster: Cluster, scene: Scene, settings, layout, tile_size, origin):
        future = submit_frame(cluster, scene, settings, layout, tile_size)
        self.frames[key] = PendingFrame(future, scene, settings, layout, origin)

    def take(self, key) -> PendingFrame | None:
        return self.frames.pop(key, None)

    def cancel_all(self) -> None:
        for pending in self.frames.values():
            pending.future.cancel()
        self.frames.clear()


frames = FrameQueue()
