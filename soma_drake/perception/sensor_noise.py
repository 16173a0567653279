"""Realistic sensor faults applied to rendered images (seeded, configurable).

Depth: a close-range stereo / structured-light camera (RealSense D405-like) has
  * axial noise growing with the square of the distance, sigma_z = z^2 * s / (f * b)
    for a disparity noise of s pixels, focal length f (pixels) and baseline b;
  * flying pixels at depth edges (a mixture of foreground and background depth, the
    spike artefacts of the paper's §4.2);
  * dropouts: the band of background that the second imager cannot see beside a
    foreground edge (stereo occlusion, on the side of the baseline), random misses at
    edges and isolated misses;
  * quantisation to the depth unit.
Colour: global exposure and white-balance changes (lighting changes, paper §4.1),
vignetting, and per-pixel Gaussian noise.
"""

# No `from __future__ import annotations`: yaml_load_typed reads the config field types.
from dataclasses import dataclass, field, replace

import numpy as np

from soma_drake.perception.camera import CameraIntrinsics, View


@dataclass
class DepthNoiseConfig:
    """Depth camera faults; the defaults are a D405-like camera used at 0.2-0.5 m."""

    baseline: float = 0.018          # m, stereo baseline (along the camera's +x)
    disparity_noise: float = 0.05    # pixels, 1-sigma sub-pixel disparity error
    flying_pixel_probability: float = 0.5   # per pixel on a depth edge
    edge_threshold: float = 0.004    # m, a depth step larger than this is an edge
    edge_dropout_probability: float = 0.15  # per pixel on a depth edge
    dropout_probability: float = 0.002      # per pixel anywhere
    stereo_occlusion: bool = True
    depth_quantum: float = 0.0001    # m (D405 depth unit)
    seed: int = 0


@dataclass
class ColorNoiseConfig:
    """Colour camera faults and lighting changes."""

    exposure_range: list[float] = field(default_factory=lambda: [0.8, 1.2])   # global gain
    white_balance_jitter: float = 0.06                 # per-channel gain +- this
    offset_range: list[float] = field(default_factory=lambda: [-8.0, 8.0])   # added per channel, 0..255
    vignetting: float = 0.25          # brightness lost at the image corners
    pixel_noise: float = 3.0          # 1-sigma per pixel and channel, 0..255
    seed: int = 0


NO_DEPTH_NOISE = DepthNoiseConfig(disparity_noise=0.0, flying_pixel_probability=0.0,
                                  edge_dropout_probability=0.0, dropout_probability=0.0,
                                  stereo_occlusion=False, depth_quantum=0.0)


def depth_sigma(z: np.ndarray, fx: float, config: DepthNoiseConfig) -> np.ndarray:
    """1-sigma axial depth noise (m) at z-depth z."""
    return np.square(z) * config.disparity_noise / (fx * config.baseline)


def apply_depth_noise(depth: np.ndarray, intrinsics: CameraIntrinsics, config: DepthNoiseConfig,
                      rng: np.random.Generator | None = None) -> np.ndarray:
    """A noisy copy of a clean z-depth image (0 = no measurement)."""
    rng = np.random.default_rng(config.seed) if rng is None else rng
    d = np.asarray(depth, dtype=np.float64).copy()
    valid = d > 0
    H, W = d.shape
    out = d.copy()
    # Edges: pixels whose 4-neighbour differs by more than the threshold.
    edge = np.zeros_like(valid)
    partner = np.zeros_like(d)
    for dy, dx in ((0, 1), (0, -1), (1, 0), (-1, 0)):
        shifted = np.zeros_like(d)
        ys = slice(max(dy, 0), H + min(dy, 0))
        yd = slice(max(-dy, 0), H + min(-dy, 0))
        xs = slice(max(dx, 0), W + min(dx, 0))
        xd = slice(max(-dx, 0), W + min(-dx, 0))
        shifted[yd, xd] = d[ys, xs]
        step = valid & (shifted > 0) & (np.abs(shifted - d) > config.edge_threshold)
        new = step & ~edge
        partner[new] = shifted[new]
        edge |= step
    if config.flying_pixel_probability > 0:
        fly = edge & (rng.random(d.shape) < config.flying_pixel_probability)
        t = rng.random(d.shape)
        out[fly] = (1 - t[fly]) * d[fly] + t[fly] * partner[fly]
    if config.disparity_noise > 0:
        out[valid] += rng.standard_normal(int(valid.sum())) * depth_sigma(out[valid], intrinsics.fx, config)
    drop = ~valid
    if config.stereo_occlusion and config.baseline > 0:
        drop |= _stereo_occlusion(d, intrinsics.fx * config.baseline)
    if config.edge_dropout_probability > 0:
        drop |= edge & (rng.random(d.shape) < config.edge_dropout_probability)
    if config.dropout_probability > 0:
        drop |= rng.random(d.shape) < config.dropout_probability
    if config.depth_quantum > 0:
        out = np.round(out / config.depth_quantum) * config.depth_quantum
    out[drop] = 0.0
    return out.astype(np.float32)


def _stereo_occlusion(d: np.ndarray, fb: float, max_shift: int = 24) -> np.ndarray:
    """Pixels the second imager (at +baseline along x) cannot see: a pixel at u is hidden
    when a nearer pixel at u + k has a disparity larger by at least k."""
    with np.errstate(divide="ignore"):
        disp = np.where(d > 0, fb / np.where(d > 0, d, 1.0), 0.0)
    hidden = np.zeros(d.shape, dtype=bool)
    W = d.shape[1]
    for k in range(1, min(max_shift, W - 1) + 1):
        ahead = disp[:, k:]
        hidden[:, :-k] |= (ahead - disp[:, :-k] >= k) & (d[:, :-k] > 0)
    return hidden


def apply_color_noise(rgb: np.ndarray, config: ColorNoiseConfig,
                      rng: np.random.Generator | None = None) -> np.ndarray:
    """A copy of a clean colour image under changed lighting and with sensor noise."""
    rng = np.random.default_rng(config.seed) if rng is None else rng
    img = np.asarray(rgb, dtype=np.float32)
    H, W = img.shape[:2]
    gain = rng.uniform(*config.exposure_range)
    wb = 1.0 + rng.uniform(-config.white_balance_jitter, config.white_balance_jitter, size=3)
    offset = rng.uniform(*config.offset_range)
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    r2 = ((xx - W / 2) / (W / 2)) ** 2 + ((yy - H / 2) / (H / 2)) ** 2
    vignette = 1.0 - config.vignetting * r2 / 2.0
    out = (img * (gain * wb)[None, None, :] + offset) * vignette[:, :, None]
    if config.pixel_noise > 0:
        out += rng.standard_normal(out.shape).astype(np.float32) * config.pixel_noise
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def noisy_view(view: View, rng: np.random.Generator, depth: DepthNoiseConfig | None = None,
               color: ColorNoiseConfig | None = None) -> View:
    """The view with the configured faults applied to its images (None: leave as is)."""
    d = view.depth if (view.depth is None or depth is None) else apply_depth_noise(
        view.depth, view.intrinsics, depth, rng)
    c = view.rgb if (view.rgb is None or color is None) else apply_color_noise(view.rgb, color, rng)
    return replace(view, depth=d, rgb=c)
