"""The one function a Dask worker runs for Ember: load the client's kernel, call into it.

This module uses the standard library only and is sent by value (distributed.py's
`detached_entry`), so a worker needs none of Ember's packages: inside Blender the kernel is
`bl_ext.<repo>.ember.kernel`, a name no worker can import. The kernel
itself travels as data (its sources, keyed by their hash) and is imported on the worker from a
folder under a private name, as workers.py's worker processes import it; the hash in the name
keeps two clients with different kernels on one cluster apart.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import shutil
import sys
import tempfile
from pathlib import Path


def run(kernel: dict, entry: str, *args):
    """Call `distributed.<entry>(*args)` of the kernel in `kernel` ({"key", "files"})."""
    module = importlib.import_module(load_kernel(kernel) + ".distributed")
    return getattr(module, entry)(*args)


def load_kernel(kernel: dict) -> str:
    """The private package name of this kernel on this worker, imported once per process."""
    name = "_ember_kernel_" + kernel["key"]
    if name in sys.modules:
        return name
    folder = Path(tempfile.gettempdir()) / f"ember-kernel-{kernel['key']}"
    if not (folder / "__init__.py").is_file():
        _write_kernel(folder, kernel["files"])
    spec = importlib.util.spec_from_file_location(
        name, folder / "__init__.py", submodule_search_locations=[str(folder)]
    )
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[name]
        raise
    return name


def _write_kernel(folder: Path, files: dict[str, bytes]) -> None:
    """Write the sources to a fresh folder, then rename it into place: worker processes on one
    machine race to do this, and a half-written folder must never be imported."""
    staging = Path(tempfile.mkdtemp(prefix=folder.name + ".", dir=folder.parent))
    for name, source in files.items():
        (staging / name).write_bytes(source)
    try:
        os.rename(staging, folder)
    except OSError:  # another process was first: its folder holds the same files
        shutil.rmtree(staging, ignore_errors=True)
