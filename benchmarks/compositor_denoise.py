"""Cycles at 1 spp: its own denoiser against the compositor's Denoise node, under bpy.

    ./ember python benchmarks/compositor_denoise.py [--resolution 128] [--reference-spp 512]

Renders the Cornell box (examples/cornell_box.py) with Cycles on the CPU (adaptive sampling,
clamping and denoising off) at --reference-spp for a reference and at 1 spp, then the 1-spp
image denoised by Cycles (Open Image Denoise, Albedo and Normal, Accurate prefilter: Cycles'
defaults) and by a compositor Denoise node in several set-ups: colour alone, with Cycles'
Denoising Albedo / Normal passes (view layer Denoising Data) linked, with HDR off, with the Fast
and None prefilters. Prints each image's relative RMSE against the reference,
sqrt(mean((x - r)^2 / (r^2 + 1e-2))) (the reference's own noise is not subtracted: Cycles gives
no variance; at 512 spp it adds about 0.35 / sqrt(512) = 0.015 in quadrature), and its mean.
docs/denoise/README.md has the figures and what they say about the node.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import bpy
import numpy as np

from ember.examples import cornell_box
from ember.kernel.film import REL_EPS

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests" / "integration"))
from render_bpy import load_pixels  # noqa: E402

# (label, link the Denoising Albedo / Normal passes, HDR, prefilter); the last set-up leaves the
# node's output unlinked, so the file holds the Render Layers image as rendered.
NODE_SETUPS = (
    ("node, colour only", False, True, "Accurate"),
    ("node, albedo + normal", True, True, "Accurate"),
    ("node, albedo + normal, HDR off", True, False, "Accurate"),
    ("node, albedo + normal, Fast prefilter", True, True, "Fast"),
    ("node, albedo + normal, no prefilter", True, True, "None"),
    ("node not linked to the Group Output", True, True, None),
)


def cycles_scene(resolution: int, spp: int, seed: int = 0):
    """The Cornell box for an unbiased Cycles render: CPU, no adaptive sampling (its stopping
    depends on the noise it sees), no clamping (biased), no denoising, a 32-bit linear EXR
    under the Standard view transform (no tone curve)."""
    scene = cornell_box.build(resolution=resolution, samples=spp)
    scene.render.engine = "CYCLES"
    c = scene.cycles
    c.device, c.samples, c.seed = "CPU", spp, seed
    c.use_adaptive_sampling = c.use_denoising = False
    c.sample_clamp_direct = c.sample_clamp_indirect = 0.0
    settings = scene.render.image_settings
    settings.file_format, settings.color_depth = "OPEN_EXR", "32"
    scene.view_settings.view_transform = "Standard"
    return scene


def shoot(scene, folder: Path, name: str) -> np.ndarray:
    """F12 to a float EXR; its linear RGB, row 0 at the top."""
    scene.render.filepath = str(folder / name)
    bpy.ops.render.render(write_still=True)
    return load_pixels(folder / f"{name}.exr")[..., :3].astype(np.float64)


def denoise_node(scene, guides: bool, hdr: bool, prefilter: str | None) -> None:
    """Render Layers -> Denoise -> Group Output (5.x: scene.compositing_node_group); prefilter
    None: Denoise's output linked nowhere."""
    scene.view_layers[0].cycles.denoising_store_passes = True  # Denoising Albedo / Normal
    tree = bpy.data.node_groups.new("Compositing", "CompositorNodeTree")
    tree.interface.new_socket("Image", in_out="OUTPUT", socket_type="NodeSocketColor")
    scene.compositing_node_group = tree
    layers = tree.nodes.new("CompositorNodeRLayers")
    node = tree.nodes.new("CompositorNodeDenoise")
    output = tree.nodes.new("NodeGroupOutput")
    tree.links.new(layers.outputs["Image"], node.inputs["Image"])
    if guides:
        tree.links.new(layers.outputs["Denoising Albedo"], node.inputs["Albedo"])
        tree.links.new(layers.outputs["Denoising Normal"], node.inputs["Normal"])
    node.inputs["HDR"].default_value = hdr
    if prefilter is None:
        return
    node.inputs["Prefilter"].default_value = prefilter
    tree.links.new(node.outputs["Image"], output.inputs["Image"])


def rel_rmse(image: np.ndarray, ref: np.ndarray) -> float:
    return float(np.sqrt(np.mean((image - ref) ** 2 / (ref**2 + REL_EPS))))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--resolution", type=int, default=128)
    parser.add_argument("--reference-spp", type=int, default=512)
    args = parser.parse_args()
    folder = Path(tempfile.mkdtemp(prefix="ember-compositor-denoise-"))
    res = args.resolution
    t0 = time.perf_counter()
    ref = shoot(cycles_scene(res, args.reference_spp, seed=7), folder, "reference")
    print(f"Cycles Cornell box {res}x{res}; reference {args.reference_spp} spp "
          f"({time.perf_counter() - t0:.0f} s); bpy {bpy.app.version_string}")  # fmt: skip
    images = {"raw 1 spp": shoot(cycles_scene(res, 1), folder, "raw")}
    scene = cycles_scene(res, 1)
    scene.cycles.use_denoising, scene.cycles.denoiser = True, "OPENIMAGEDENOISE"
    images["Cycles' denoiser (defaults)"] = shoot(scene, folder, "cycles")
    for k, (label, guides, hdr, prefilter) in enumerate(NODE_SETUPS):
        scene = cycles_scene(res, 1)
        denoise_node(scene, guides, hdr, prefilter)
        images[label] = shoot(scene, folder, f"node{k}")
    for label, image in images.items():
        ratio = image.mean() / ref.mean()
        print(f"{label:40s} relRMSE {rel_rmse(image, ref):.4f}, mean/ref {ratio:.4f}")


if __name__ == "__main__":
    main()
