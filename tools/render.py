"""Render a .blend with Ember through the bpy module, as `blender -b FILE -E EMBER -f N -o PATH`.

    ./ember python tools/render.py scene.blend -f 1 -o out/frame_####
    ./ember python tools/render.py scene.blend -a -s 1 -e 24 -F OPEN_EXR

Registers the add-on from this checkout, opens the file and renders each frame the way Blender's
`-f`/`-a` do (`render.render(animation=True)` over that frame range), so the output is named by
Blender's rules: `//` is the .blend's folder, `#`s become the zero-padded frame number (four
digits appended when there are none) and the format's extension is added. Frame, output path
and format come from the file unless given. Ctrl-C keeps the samples traced so far, writes that
frame and stops (exit status 130); a render error exits with status 1. A mistake the user can
fix (a missing or unreadable .blend, an unknown scene, engine or format, an empty frame range,
an output path that cannot be written) is one line on stderr, checked before anything renders,
and exit status 2. `--scheduler ADDRESS` renders on a Dask cluster (scene.ember.scheduler); an
animation then goes out frame by frame, as many frames at once as the cluster has workers.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import re
import sys
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent
EXIT_RENDER_ERROR, EXIT_USAGE, EXIT_CANCELLED = 1, 2, 130


class UsageError(Exception):
    """A mistake in the command line or the file, said in one line (exit status 2)."""


def import_checkout():
    """This checkout as the package `ember` (./ember's venv links it so; else load it by path)."""
    try:
        import ember

        if Path(ember.__file__).resolve().parent == REPO_ROOT:
            return ember
        sys.exit(f"render: `ember` resolves to {ember.__file__}, not this checkout {REPO_ROOT}")
    except ImportError:
        spec = importlib.util.spec_from_file_location(
            "ember", REPO_ROOT / "__init__.py", submodule_search_locations=[str(REPO_ROOT)]
        )
        module = importlib.util.module_from_spec(spec)
        sys.modules["ember"] = module
        spec.loader.exec_module(module)
        return module


def set_enum(data, name: str, value: str, what: str, also: tuple[str, ...] = ()) -> None:
    """data.name = value, or a UsageError listing the accepted values. They are read from
    Blender's TypeError, which knows the dynamic items (registered engines) that the
    property's static enum_items lack."""
    try:
        setattr(data, name, value)
    except TypeError as exc:
        found = re.search(r"not found in \((.*)\)", str(exc))
        accepted = found.group(1).replace("'", "") if found else "see Blender's list"
        accepted = ", ".join([accepted, *also])
        raise UsageError(f"unknown {what} {value!r} (one of: {accepted})") from None


def set_file_format(image_settings, file_format: str) -> None:
    """Blender's `-F`. Blender 5 selects multilayer EXR and video through media_type; before
    that they were file formats like the others."""
    media = {"OPEN_EXR_MULTILAYER": "MULTI_LAYER_IMAGE", "FFMPEG": "VIDEO"}
    if not hasattr(image_settings, "media_type"):
        set_enum(image_settings, "file_format", file_format, "format (-F)")
    elif file_format in media:
        image_settings.media_type = media[file_format]
    else:
        image_settings.media_type = "IMAGE"
        set_enum(image_settings, "file_format", file_format, "format (-F)", tuple(media))


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("blend", type=Path, help="the .blend file to render")
    frames = parser.add_mutually_exclusive_group()
    frames.add_argument("-f", "--render-frame", type=int, help="render this frame")
    frames.add_argument("-a", "--render-anim", action="store_true", help="render the frame range")
    parser.add_argument("-s", "--frame-start", type=int, help="first frame of -a")
    parser.add_argument("-e", "--frame-end", type=int, help="last frame of -a")
    parser.add_argument("-j", "--frame-jump", type=int, help="frame step of -a")
    parser.add_argument("-o", "--render-output", help="output path (# = frame digits, // = here)")
    parser.add_argument("-F", "--render-format", help="PNG, OPEN_EXR, OPEN_EXR_MULTILAYER, ...")
    parser.add_argument("-E", "--engine", default="EMBER", help="render engine (default EMBER)")
    parser.add_argument("-S", "--scene", help="scene name (default: the file's active scene)")
    parser.add_argument("--samples", type=int, help="override scene.ember.samples")
    parser.add_argument(
        "--scheduler",
        help="render on a Dask cluster: tcp://HOST:PORT, or local:N worker processes here",
    )
    return parser.parse_args(argv)


def frames_to_render(scene, args: argparse.Namespace) -> list[int]:
    """-f N: [N]; -a: the range (with -s/-e/-j); neither: the file's current frame."""
    if not args.render_anim:
        return [scene.frame_current if args.render_frame is None else args.render_frame]
    start = scene.frame_start if args.frame_start is None else args.frame_start
    end = scene.frame_end if args.frame_end is None else args.frame_end
    step = scene.frame_step if args.frame_jump is None else args.frame_jump
    if step < 1:
        raise UsageError(f"frame step {step} must be 1 or more (-j)")
    if start > end:
        raise UsageError(f"no frames to render: start frame {start} is after end frame {end}")
    return list(range(start, end + 1, step))


def blender_error(exc: Exception) -> str:
    """Blender's RuntimeError text in one line: its reports, each "Error: ...", joined."""
    lines = [line.strip().removeprefix("Error: ") for line in str(exc).splitlines()]
    return "; ".join(line for line in lines if line)


def open_blend(bpy, path: Path) -> None:
    """Open the .blend, or a UsageError saying why not (Blender raises RuntimeError with its
    own "Error: ..." text)."""
    if not path.is_file():
        reason = "it is a folder" if path.is_dir() else "no such file"
        raise UsageError(f"cannot open {path}: {reason}")
    try:
        bpy.ops.wm.open_mainfile(filepath=str(path.resolve()))
    except RuntimeError as exc:
        raise UsageError(f"cannot open {path}: {blender_error(exc)}") from None


def choose_scene(bpy, name: str | None):
    """-S NAME, or the file's active scene."""
    if name is None:
        return bpy.context.scene
    scene = bpy.data.scenes.get(name)
    if scene is None:
        names = ", ".join(repr(s.name) for s in bpy.data.scenes)
        raise UsageError(f"no scene {name!r} in the file (its scenes: {names})")
    return scene


def output_path(bpy, scene, frame: int) -> Path:
    """Where Blender writes `frame`: the output path with // and # resolved, extension added."""
    return Path(bpy.path.abspath(scene.render.frame_path(frame=frame)))


def check_writable(path: Path) -> None:
    """Fail before rendering, not after (Blender renders the whole frame, then says it cannot
    save it). Creates the folder, as Blender would when saving."""
    for folder in path.parents:
        if folder.exists() and not folder.is_dir():
            raise UsageError(f"cannot write {path}: {folder} is a file, not a folder")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise UsageError(f"cannot write {path}: {reason} ({exc.filename})") from None
    if path.is_dir():
        raise UsageError(f"cannot write {path}: it is a folder")
    writable = os.access(path, os.W_OK) if path.exists() else os.access(path.parent, os.W_OK)
    if not writable:
        raise UsageError(f"cannot write {path}: permission denied")


def render_frame(bpy, scene, frame: int) -> Path:
    """Render and write one frame as Blender's animation renderer does; return its path."""
    scene.frame_start = scene.frame_end = frame
    bpy.ops.render.render(animation=True, scene=scene.name)
    return output_path(bpy, scene, frame)


def prepare(bpy, args: argparse.Namespace):
    """Open the file and apply the options: (scene, frames), or a UsageError."""
    if args.samples is not None and args.samples < 1:
        raise UsageError(f"--samples {args.samples} must be 1 or more")
    open_blend(bpy, args.blend)
    scene = choose_scene(bpy, args.scene)
    set_enum(scene.render, "engine", args.engine, "render engine (-E)")
    if args.render_output is not None:
        scene.render.filepath = args.render_output
    if args.render_format is not None:
        set_file_format(scene.render.image_settings, args.render_format)
    if args.samples is not None and hasattr(scene, "ember"):
        scene.ember.samples = args.samples
    if args.scheduler is not None and hasattr(scene, "ember"):
        scene.ember.scheduler = args.scheduler
    frames = frames_to_render(scene, args)
    for frame in frames:
        check_writable(output_path(bpy, scene, frame))
    return scene, frames


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    import bpy  # noqa: TID251 - the headless command drives Blender through the bpy module

    ember = import_checkout()
    if not hasattr(bpy.types.Scene, "ember"):
        ember.register()
    from ember.engine import final

    try:
        scene, frames = prepare(bpy, args)
    except UsageError as exc:
        print(f"render: {exc}", file=sys.stderr)
        return EXIT_USAGE
    queue = None
    if args.scheduler and scene.render.engine == "EMBER" and len(frames) > 1:
        from ember.engine import distributed

        try:
            ahead = distributed.cluster_for(args.scheduler).worker_threads()
        except distributed.ClusterError as exc:
            print(f"render: {exc}", file=sys.stderr)
            return EXIT_RENDER_ERROR
        queue = distributed.frames
    try:
        return render_frames(bpy, scene, frames, final, queue, ahead if queue else 0)
    finally:
        if queue is not None:
            queue.cancel_all()  # frames submitted but not written (an error, Ctrl-C)


def render_frames(bpy, scene, frames: list[int], final, queue, ahead: int) -> int:
    """Render and write each frame; the exit status. With a FrameQueue (an animation on a
    cluster) frames are exported and submitted up to `ahead` frames before they are written,
    so the cluster renders that many at once (engine/distributed.py)."""
    submitted = 0
    for index, frame in enumerate(frames):
        try:
            while queue is not None and submitted < min(index + 1 + ahead, len(frames)):
                submit_frame(bpy, scene, frames[submitted], queue)
                submitted += 1
            path = render_frame(bpy, scene, frame)
        except RuntimeError as exc:  # an engine error reported through self.report
            print(f"render: frame {frame} failed: {blender_error(exc)}", file=sys.stderr)
            return EXIT_RENDER_ERROR
        print(f"render: frame {frame} -> {path}", flush=True)
        if final.last_stats.get("cancelled"):
            print("render: cancelled; the frame keeps the samples traced so far", file=sys.stderr)
            return EXIT_CANCELLED
    return 0


def submit_frame(bpy, scene, frame: int, queue) -> None:
    """Export `frame` through Blender's render pipeline and submit it to the cluster whole:
    the engine's render() only submits while the queue is `submitting`, and nothing is
    written (no write_still); the frame's own render later writes the worker's films."""
    scene.frame_set(frame)
    queue.submitting = True
    try:
        bpy.ops.render.render(scene=scene.name)
    finally:
        queue.submitting = False


if __name__ == "__main__":
    sys.exit(main())
