"""Render settings: how many samples, which estimator, which stopping rule.

Bounce counting follows Cycles: ``max_bounces = n`` allows n + 1 reflections after the camera hit,
so 0 is direct lighting only and a closed furnace gives Le (1 - rho^(n+2)) / (1 - rho)
(measured with bpy 5.3: a camera inside an emissive diffuse sphere gives 0.75 at n = 0, rho = 0.5).
The per-type limits count the same way, each over its own kind of scatter (Cycles'
path_state_next): diffuse reflections, glossy reflections (mirrors included), transmissions
(refraction and translucency); a vertex past any limit only collects the emission it sees.
Transparent passes count apart and without the + 1 (Cycles' transparent_max_bounces): after
that many passes the next surface ends the path.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

Strategy = Literal["mis", "nee", "bsdf"]
Pattern = Literal["sobol", "independent"]
RouletteRule = Literal["pbrt", "cycles"]
Workers = Literal["auto", "threads", "processes"]
PixelFilterKind = Literal["box", "gaussian", "blackman_harris"]
Heuristic = Literal["power", "balance"]
LightSampling = Literal["solid_angle", "area"]
EnvironmentSampling = Literal["importance", "uniform"]
BOUNCE_LIMITS = (
    "max_bounces", "diffuse_bounces", "glossy_bounces", "transmission_bounces",
    "transparent_max_bounces",
)  # fmt: skip


def every_bounce_limit(n: int) -> dict[str, int]:
    """RenderSettings keywords setting every bounce limit to n (Cycles' per-type defaults would
    otherwise stop diffuse paths after 4 diffuse bounces whatever max_bounces says)."""
    return dict.fromkeys(BOUNCE_LIMITS, n)


# The path state keeps 12 bits per counter (state.py); Blender's limits stop at 1024.
MAX_BOUNCE_LIMIT = 4000


@dataclass(frozen=True)
class RenderSettings:
    """samples: samples per pixel (the upper limit when a time limit or noise target is set).
    strategy: "mis" combines light sampling (NEE) and BSDF sampling (Veach 1997, ch. 9);
        "nee" and "bsdf" use one technique alone (for measurement; both unbiased).
    heuristic / mis_power: MIS weights, the power heuristic with this exponent (Veach's beta;
        1 is the balance heuristic).
    light_sampling: how NEE picks a point on an emitting triangle or rectangle (two triangles
        that make one, rectangles.py): "solid_angle" samples its solid angle uniformly where it
        is large (Arvo 1995; Urena et al. 2013 for rectangles), which removes the 1/d^2 noise
        near big lights; "area" samples its area uniformly, as the seed renderer did.
    environment_sampling: how NEE samples an environment image: "importance" in proportion to
        its radiance (environment.py), "uniform" over the sphere (for measurement).
    sampler: the sample pattern, "sobol" (Owen-scrambled Sobol) or "independent" (sampler.py).
    max_bounces, diffuse_bounces, glossy_bounces, transmission_bounces: bounce limits, total and
        per type, counted as in Cycles (see above); transparent_max_bounces: transparent passes.
    pixel_filter / filter_width: the film's pixel filter and its width in pixels (camera.py;
        Cycles defaults to Blackman-Harris 1.5, the kernel to the box of width 1).
    clamp_direct / clamp_indirect: Cycles' Clamp Direct / Indirect (0 = off, the kernel's
        default; Cycles' is 0 and 10): each contribution's R + G + B is limited to 3x the value,
        direct ones (found at the camera's vertex) and indirect ones apart. Biased: removes
        fireflies at the cost of energy.
    russian_roulette: terminate low-throughput paths after `rr_min_depth` reflections (unbiased),
        surviving with min(1, max throughput) ("pbrt") or its square root ("cycles").
    batch_size: paths traced together; bounds memory (190 bytes a path measured at 65536 paths,
        benchmarks/memory.py).
    threads: how many batches trace at once, on threads of this process or worker processes.
    workers: "threads", "processes" (each with its own copy of the scene: scales past the GIL,
        costs a start-up of about a quarter of a second), or "auto": processes for renders
        of two or more threads long enough to repay the start (workers.PROCESS_MIN_PATHS,
        and no time limit under workers.PROCESS_MIN_SECONDS).
    time_limit: seconds; no new batch starts after it (0 = none). The film keeps what is done.
    noise_target: relative RMSE the whole image should reach (0 = off; Film.relative_rmse_estimate
        measures it). Samples then go where they reduce it most, up to `samples` per pixel
        (adaptive.py says how a pixel's count stays independent of its own samples, so its
        mean stays unbiased).
    adaptive_min_samples: the uniform pilot every pixel gets before the adaptive decision.
    """

    samples: int = 16
    # Cycles' names and defaults (Blender 5.x: blender/addon/properties.py).
    max_bounces: int = 12
    diffuse_bounces: int = 4
    glossy_bounces: int = 4
    transmission_bounces: int = 12
    transparent_max_bounces: int = 8
    strategy: Strategy = "mis"
    heuristic: Heuristic = "power"
    mis_power: float = 2.0
    light_sampling: LightSampling = "solid_angle"
    environment_sampling: EnvironmentSampling = "importance"
    seed: int = 0
    sampler: Pattern = "sobol"
    pixel_filter: PixelFilterKind = "box"
    filter_width: float = 1.0
    clamp_direct: float = 0.0
    clamp_indirect: float = 0.0
    russian_roulette: bool = True
    # Chosen by efficiency, 1 / (time x relMSE), at 64 spp with Sobol on the Cornell boxes and
    # a closed emissive room (large light, small lights, room; lower is better, relative to
    # PBRT's rule from vertex 3): Cycles' rule from vertex 5: 0.78, 1.00, 0.33; from 3: 0.90,
    # 1.01, 0.62; from 8: 0.83, 1.09, 0.30; PBRT's rule from vertex 2: 1.19, 1.13, 1.41.
    rr_min_depth: int = 5
    rr_rule: RouletteRule = "cycles"
    batch_size: int = 1 << 16
    threads: int = 2
    workers: Workers = "auto"
    time_limit: float = 0.0
    noise_target: float = 0.0
    adaptive_min_samples: int = 16

    def __post_init__(self) -> None:
        if self.samples < 1:
            raise ValueError("samples must be >= 1")
        for name in BOUNCE_LIMITS:
            if not (0 <= getattr(self, name) <= MAX_BOUNCE_LIMIT):
                raise ValueError(f"{name} must be in [0, {MAX_BOUNCE_LIMIT}]")
        if self.strategy not in ("mis", "nee", "bsdf"):
            raise ValueError(f"strategy must be 'mis', 'nee' or 'bsdf', not {self.strategy!r}")
        if self.heuristic not in ("power", "balance"):
            raise ValueError(f"heuristic must be 'power' or 'balance', not {self.heuristic!r}")
        if self.light_sampling not in ("solid_angle", "area"):
            raise ValueError(
                f"light_sampling must be 'solid_angle' or 'area', not {self.light_sampling!r}"
            )
        if self.environment_sampling not in ("importance", "uniform"):
            raise ValueError(
                "environment_sampling must be 'importance' or 'uniform', "
                f"not {self.environment_sampling!r}"
            )
        if not (0.0 < self.mis_power <= 16.0):
            raise ValueError("mis_power must be in (0, 16]")
        if self.sampler not in ("sobol", "independent"):
            raise ValueError(f"sampler must be 'sobol' or 'independent', not {self.sampler!r}")
        if self.workers not in ("auto", "threads", "processes"):
            raise ValueError(
                f"workers must be 'auto', 'threads' or 'processes', not {self.workers!r}"
            )
        if self.rr_rule not in ("pbrt", "cycles"):
            raise ValueError(f"rr_rule must be 'pbrt' or 'cycles', not {self.rr_rule!r}")
        if self.batch_size < 1 or self.threads < 1:
            raise ValueError("batch_size and threads must be >= 1")
        if not (self.clamp_direct >= 0 and self.clamp_indirect >= 0):
            raise ValueError("clamp_direct and clamp_indirect must be >= 0 (0 = off)")
        if self.time_limit < 0:
            raise ValueError("time_limit must be >= 0 (0 = no limit)")
        if self.noise_target < 0:
            raise ValueError("noise_target must be >= 0 (0 = off)")
        if self.adaptive_min_samples < 4:
            raise ValueError("adaptive_min_samples must be >= 4")

    @property
    def mis_exponent(self) -> float:
        """The exponent of the power heuristic; the balance heuristic is the power 1."""
        return 1.0 if self.heuristic == "balance" else float(self.mis_power)
