"""Pictures and movies of trajectory files (``torchsph render``).

One frame to PNG (or JPG/PDF/SVG), a run to GIF (Pillow) or MP4 (ffmpeg). 2D scenes are
drawn as scatter plots with markers as large as the particles; 3D scenes as an
orthographic projection onto the plane perpendicular to gravity's normal (horizontal
axis, up axis), fluid depth-sorted and walls subsampled and faded. Several scenes are
tiled in a grid. Frames are drawn by updating one set of artists (``set_offsets`` /
``set_array``) on an Agg canvas (no pyplot, no screen), never by re-plotting; GIF frames
are mapped onto one fixed palette (``_save_gif``), ~10x faster than matplotlib's
PillowWriter. 20k particles: ~0.1 s per frame on one CPU core, almost all of it Agg
drawing the markers.
"""

from __future__ import annotations

import math
import os
import shutil
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import h5py
import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg  # no pyplot: no screen needed
from matplotlib.colors import Normalize
from matplotlib.figure import Figure

from torchsph.io import num_frames, open_trajectory, scene_status, select_scenes
from torchsph.schema import read_discretisation

#: colour name -> (dataset it needs, colorbar label with units, colormap)
COLORS: dict[str, tuple[str, str, str]] = {
    "speed": ("velocity", r"speed $|\mathbf{v}|$ (m/s)", "viridis"),
    "alpha": ("alpha", r"polymer fraction $\alpha_1$ (–)", "coolwarm"),
    "viscosity": ("viscosity", r"viscosity $\eta$ (Pa s)", "magma"),
    "drag": ("drag", r"drag coefficient $C_d$ (–)", "plasma"),
}
#: the colorbar label of ``viscosity`` by the dataset's ``units`` (the scene's ``viscosity_units``, physics.md A6)
VISCOSITY_LABELS = {"Pa s": r"viscosity $\eta$ (Pa s)", "m^2/s": r"kinematic viscosity $\nu$ (m²/s)"}
STILL_SUFFIXES = (".png", ".jpg", ".jpeg", ".pdf", ".svg")
MOVIE_SUFFIXES = (".gif", ".mp4")
STATIC_WALL_COLOR = "0.65"
MOVING_WALL_COLOR = "0.3"
MAX_WALL_POINTS_3D = 20000


def _attr(value: Any) -> Any:
    if isinstance(value, bytes):
        return value.decode()
    return value


def _lookup(sources: Sequence[Any], *keys: str) -> Any:
    """First value found under any of ``keys`` in attrs mappings or parsed config dicts."""
    for src in sources:
        if src is None:
            continue
        for key in keys:
            if key in src:
                return _attr(src[key])
            # dotted keys inside nested dicts (a parsed YAML config)
            node: Any = src
            for part in key.split("."):
                if isinstance(node, dict) and part in node:
                    node = node[part]
                else:
                    node = None
                    break
            if node is not None and isinstance(src, dict):
                return node
    return None


def _parse_config(f: h5py.File) -> dict:
    text = _attr(f.attrs.get("config", ""))
    if not text:
        return {}
    try:
        import yaml

        cfg = yaml.safe_load(text)
    except Exception:
        return {}
    return cfg if isinstance(cfg, dict) else {}


def estimate_radius(x: np.ndarray, sample: int = 256) -> float:
    """Particle radius r from the median nearest-neighbour distance (spacing 2r).

    Args:
        x: (N, D) positions.
        sample: number of particles whose nearest neighbour is searched.

    Returns:
        r, half the median nearest-neighbour distance (1.0 for fewer than 2 particles).
    """
    x = np.asarray(x, dtype=np.float64)
    n = x.shape[0]
    if n < 2:
        return 1.0
    rng = np.random.default_rng(0)
    idx = rng.choice(n, size=min(sample, n), replace=False)
    q = x[idx]
    best = np.full(len(idx), np.inf)
    for start in range(0, n, 65536):
        block = x[start : start + 65536]
        d2 = ((q[:, None, :] - block[None, :, :]) ** 2).sum(-1)
        d2[d2 <= 0.0] = np.inf  # self and duplicates
        best = np.minimum(best, d2.min(1))
    finite = best[np.isfinite(best)]
    if finite.size == 0:
        return 1.0
    return 0.5 * float(np.sqrt(np.median(finite)))


@dataclass
class _Scene:
    name: str
    group: h5py.Group
    num_frames: int
    fluid: np.ndarray
    static: np.ndarray
    moving: np.ndarray
    radius: float
    lo: np.ndarray | None = None  # (2,) view-plane bounds
    hi: np.ndarray | None = None
    status: str = "ok"
    time: np.ndarray = field(default_factory=lambda: np.zeros(0))
    artists: dict = field(default_factory=dict)


def _view_axes(dim: int, cfg: dict) -> tuple[int, int, int | None]:
    """(horizontal, up, depth) axes of the view; up is the axis gravity acts along."""
    if dim == 1:
        return 0, 0, None
    if dim == 2:
        return 0, 1, None
    g = _lookup([cfg], "gravity")
    up = 1
    if isinstance(g, (list, tuple)) and len(g) == 3 and any(float(v) != 0 for v in g):
        up = int(np.argmax(np.abs(np.asarray(g, dtype=float))))
    others = [a for a in range(3) if a != up]
    return others[0], up, others[1]


def _project(x: np.ndarray, axes: tuple[int, int, int | None]) -> np.ndarray:
    """(N, D) positions -> (N, 2) view-plane coordinates."""
    h, v, _ = axes
    if x.shape[1] == 1:
        return np.stack([x[:, 0], np.zeros(len(x))], 1)
    return np.stack([x[:, h], x[:, v]], 1)


def _fluid_at(sc: _Scene, t: int) -> np.ndarray:
    """The fluid rows present at frame t: all of them, except an emitter's slots not yet placed (the per-frame
    type −1 of ``frame_particle_type``: padding rows, NaN positions)."""
    g = sc.group
    if "frame_particle_type" not in g:
        return sc.fluid
    ft = np.asarray(g["frame_particle_type"][t])
    return sc.fluid[ft[sc.fluid] != -1]


def _colour_values(sc: _Scene, color: str, t: int) -> np.ndarray:
    """(N_fluid,) colour values of a scene's fluid at frame t."""
    g = sc.group
    fl = _fluid_at(sc, t)
    if color == "speed":
        v = g["velocity"][t][fl]
        return np.linalg.norm(v, axis=-1)
    if color == "alpha":
        a = g["alpha"][t][fl]
        return a[:, 1] if a.shape[-1] >= 2 else np.ones(len(a))
    return np.asarray(g[COLORS[color][0]][t][fl], dtype=np.float64)


def _frame_indices(tmax: int, still: bool, frame: int | None, max_frames: int | None) -> list[int]:
    if still:
        idx = -1 if frame is None else int(frame)
        if not -tmax <= idx < tmax:
            raise ValueError(f"frame {frame} out of range: the file has {tmax} frames")
        return [idx % tmax]
    frames = list(range(tmax))
    if max_frames is not None and max_frames > 0 and tmax > max_frames:
        frames = sorted(set(np.linspace(0, tmax - 1, max_frames).round().astype(int).tolist()))
    return frames


def _parse_size(size: Any) -> tuple[int, int] | None:
    if size is None:
        return None
    if isinstance(size, str):
        try:
            w, h = size.lower().split("x")
            return int(w), int(h)
        except ValueError:
            raise ValueError(f"size must look like 800x600 (pixels), got {size!r}") from None
    w, h = size
    return int(w), int(h)


def render(
    path: str | os.PathLike,
    out: str | os.PathLike,
    *,
    color: str = "speed",
    frame: int | None = None,
    scene: int | str | Sequence[int | str] | None = None,
    fps: int = 20,
    dpi: int = 100,
    max_frames: int | None = None,
    size: tuple[int, int] | str | None = None,
    bounds: tuple[Sequence[float], Sequence[float]] | None = None,
) -> Path:
    """Render a trajectory to an image (one frame) or a movie (the run).

    Args:
        path: trajectory ``.h5`` (may still be written; finished frames are used).
        out: output file; the suffix picks the kind: ``.png``/``.jpg``/``.pdf``/``.svg``
            (one frame), ``.gif`` or ``.mp4`` (all frames; mp4 needs ffmpeg on PATH).
        color: ``speed`` (|velocity|, m/s), ``alpha`` (polymer fraction alpha[..., 1];
            constant for K = 1), ``viscosity`` (Pa s, or m²/s for scenes that read their viscosities
            kinematic: the dataset's ``units``) or ``drag`` (C_d) from the optional datasets of those names.
        frame: frame index of a still (default: the last; negative counts from the end).
            Ignored for movies.
        scene: one scene (index or name), a list of them, or None for all (tiled).
        fps: movie frame rate.
        dpi: output resolution (pixels per inch).
        max_frames: movies: subsample to at most this many frames (evenly spaced).
        size: (width, height) of the output in pixels, or ``"800x600"``; default from the
            domain's aspect ratio and the number of tiles.
        bounds: ((lo_h, lo_v), (hi_h, hi_v)) view-plane window for every tile, instead of the
            scene's domain (e.g. a zoom on the region where the fluid is).

    Returns:
        The output path.

    Raises:
        ValueError: one line, for an unknown colour or suffix, a missing dataset (naming
            what the file has), a frame out of range, no finished frames, or no ffmpeg.
    """
    out = Path(out)
    _check_request(out, color)
    still = out.suffix.lower() in STILL_SUFFIXES
    pixels = _parse_size(size)
    out.parent.mkdir(parents=True, exist_ok=True)

    with open_trajectory(path) as f:
        dim = int(f.attrs["dim"])
        cfg = _parse_config(f)
        axes3 = _view_axes(dim, cfg)
        scenes = [_open_scene(f, name, cfg, color, dim, axes3) for name in select_scenes(f, scene)]
        if bounds is not None:
            for sc in scenes:
                sc.lo, sc.hi = np.asarray(bounds[0], dtype=float), np.asarray(bounds[1], dtype=float)
        tmax = max(sc.num_frames for sc in scenes)
        if tmax == 0:
            raise ValueError(f"{path}: no finished frames to render")
        frames = _frame_indices(tmax, still, frame, max_frames)
        label = viscosity_label([sc.group for sc in scenes]) if color == "viscosity" else COLORS[color][1]
        norm = _colour_norm(scenes, frames, color, axes3, path)
        fig = _make_figure(scenes, dim, axes3, color, norm, pixels, dpi, label)

        def draw(k: int) -> None:
            for sc in scenes:
                _update_scene(sc, k, color, axes3)

        _save(fig, out, frames, draw, fps, dpi, color)
    return out


def viscosity_unit_of(group: h5py.Group) -> str:
    """The unit of a scene's ``viscosity`` dataset: its ``units`` attribute, else the scene's ``viscosity_units``
    attribute, else Pa s (files written before either existed)."""
    ds = group.get("viscosity")
    u = _attr(ds.attrs.get("units")) if isinstance(ds, h5py.Dataset) else None
    if u:
        return str(u)
    return "m^2/s" if _attr(group.attrs.get("viscosity_units", "dynamic")) == "kinematic" else "Pa s"


def viscosity_label(groups: Sequence[h5py.Group]) -> str:
    """The colorbar label of ``--color viscosity`` for the scene groups drawn (they share one colorbar).

    Raises:
        ValueError: one line, when the scenes' viscosities are in different units.
    """
    units = sorted({viscosity_unit_of(g) for g in groups})
    if len(units) > 1:
        names = ", ".join(f"{g.name.strip('/')}: {viscosity_unit_of(g)}" for g in groups)
        raise ValueError(f"--color viscosity: the scenes' viscosities are in different units ({names}); "
                         f"render them one at a time (--scene)")
    u = units[0] if units else "Pa s"
    return VISCOSITY_LABELS.get(u, f"viscosity ({u})")


def _check_request(out: Path, color: str) -> None:
    """Refuse, before the file is opened, an output suffix or colour render cannot do, or .mp4 without ffmpeg.

    Raises:
        ValueError: one line.
    """
    suffix = out.suffix.lower()
    if suffix not in STILL_SUFFIXES + MOVIE_SUFFIXES:
        raise ValueError(
            f"cannot render to {out.name!r}: use one of {', '.join(STILL_SUFFIXES + MOVIE_SUFFIXES)}"
        )
    if color not in COLORS:
        raise ValueError(f"unknown color {color!r}; choose from {', '.join(COLORS)}")
    if suffix == ".mp4" and shutil.which("ffmpeg") is None:
        raise ValueError("writing .mp4 needs ffmpeg on PATH (not found); render to .gif instead")


def _save(fig: Figure, out: Path, frames: Sequence[int], draw, fps: int, dpi: int, color: str) -> None:
    """Draw ``frames`` into ``out``: one still (the suffixes of :data:`STILL_SUFFIXES`), a GIF or an MP4."""
    suffix = out.suffix.lower()
    if suffix in STILL_SUFFIXES:
        draw(frames[0])
        fig.savefig(out, dpi=dpi)
    elif suffix == ".gif":
        _save_gif(fig, out, frames, draw, fps, matplotlib.colormaps[COLORS[color][2]])
    else:
        from matplotlib.animation import FFMpegWriter

        writer = FFMpegWriter(fps=fps, codec="libx264", extra_args=["-pix_fmt", "yuv420p"])
        with writer.saving(fig, str(out), dpi):
            for k in frames:
                draw(k)
                writer.grab_frame()


def _open_scene(f: h5py.File, name: str, cfg: dict, color: str, dim: int, axes3) -> _Scene:
    """One scene group: particle kinds, frames, the particle radius (the file's attributes, torchsph.schema)
    and the domain (projected to the view plane)."""
    g = f[name]
    need = COLORS[color][0]
    if need not in g:
        have = sorted(k for k, v in g.items() if isinstance(v, h5py.Dataset))
        raise ValueError(f"--color {color} needs dataset {need!r}, which scene {name} lacks; it has: "
                         f"{', '.join(have)}")
    ptype = np.asarray(g["particle_type"][()])
    t = num_frames(g)
    time = g["diagnostics"]["time"][:t] if t else np.zeros(0)
    cfg_scenes = cfg.get("scenes") if isinstance(cfg.get("scenes"), list) else None
    scfg = cfg_scenes[int(name)] if cfg_scenes and name.isdigit() and int(name) < len(cfg_scenes) else None
    try:  # a foreign file without these attributes gets markers sized from the data (_colour_norm)
        radius = read_discretisation(f.attrs, g.attrs, scfg, cfg)["particle_radius"]
    except ValueError:
        radius = 0.0
    sc = _Scene(name=name, group=g, num_frames=t, fluid=np.flatnonzero(ptype == 0),
                static=np.flatnonzero(ptype == 1), moving=np.flatnonzero(ptype == 2), radius=float(radius),
                status=scene_status(g), time=np.asarray(time))
    sources = [g.attrs, f.attrs, scfg, cfg]
    lo = _lookup(sources, "domain_min", "domain.min")
    hi = _lookup(sources, "domain_max", "domain.max")
    if lo is not None and hi is not None and np.size(lo) == dim and np.size(hi) == dim:
        sc.lo = _project(np.asarray(lo, dtype=float).reshape(1, dim), axes3)[0]
        sc.hi = _project(np.asarray(hi, dtype=float).reshape(1, dim), axes3)[0]
    return sc


def _colour_norm(scenes: list, frames: list, color: str, axes3, path) -> Normalize:
    """Colour limits fixed over the movie; view bounds (and marker sizes of foreign files) from the data."""
    vmin, vmax = np.inf, -np.inf
    for sc in scenes:
        if sc.num_frames == 0:
            if sc.lo is None:
                sc.lo, sc.hi = np.zeros(2), np.ones(2)
            sc.radius = sc.radius or 0.01
            continue
        local = sorted({min(k, sc.num_frames - 1) for k in frames})
        if sc.radius <= 0:
            x0 = sc.group["position"][local[0]]
            fl = _fluid_at(sc, local[0])
            pick = fl if len(fl) >= 2 else np.flatnonzero(np.isfinite(x0).all(1))
            sc.radius = estimate_radius(x0[pick])
            warnings.warn(f"{path}: scene {sc.name} carries no particle_radius attribute; markers are sized "
                          f"from the particle spacing ({2 * sc.radius:.4g} m)", stacklevel=3)
        need_bounds = sc.lo is None
        blo, bhi = np.full(2, np.inf), np.full(2, -np.inf)
        for k in local:
            if color != "alpha" and len(sc.fluid):
                c = _colour_values(sc, color, k)
                c = c[np.isfinite(c)]
                if c.size:
                    vmin, vmax = min(vmin, float(c.min())), max(vmax, float(c.max()))
            if need_bounds:
                p = _project(np.asarray(sc.group["position"][k], dtype=float), axes3)
                p = p[np.isfinite(p).all(1)]
                if len(p):
                    blo, bhi = np.minimum(blo, p.min(0)), np.maximum(bhi, p.max(0))
        if need_bounds:
            if not np.isfinite(blo).all():
                blo, bhi = np.zeros(2), np.ones(2)
            sc.lo, sc.hi = blo - 2.0 * sc.radius, bhi + 2.0 * sc.radius
    if color == "alpha" or not np.isfinite(vmin):
        vmin, vmax = 0.0, 1.0
    if color == "speed":
        vmin = 0.0
    if vmax <= vmin:
        vmax = vmin + max(abs(vmin) * 1e-3, 1e-9)
    return Normalize(vmin=vmin, vmax=vmax)


def _save_gif(fig: Figure, out: Path, frames: Sequence[int], draw, fps: int, cmap) -> None:
    """Animated GIF with one fixed palette for all frames (no colour flicker).

    Faster than matplotlib's PillowWriter, whose per-frame RGBA quantisation costs ~10x
    the drawing: the palette is built once (octree) from the first frame plus the
    colormap and its blends with white and grey (antialiased marker edges), and every
    frame is mapped onto it without dithering.
    """
    from PIL import Image

    images = []
    palette = None
    for k in frames:
        draw(k)
        fig.canvas.draw()
        rgb = np.ascontiguousarray(np.asarray(fig.canvas.buffer_rgba())[..., :3])
        if palette is None:
            ramp = cmap(np.linspace(0.0, 1.0, 256))[:, :3]
            strips = [ramp * w + (1 - w) * base for w in (1.0, 0.6, 0.3) for base in (1.0, 0.65, 0.3)]
            strip = (np.stack(strips) * 255).round().astype(np.uint8)
            strip = np.repeat(strip, 8, axis=0)  # give the ramp some weight in the octree
            sample = np.concatenate([rgb.reshape(-1, 3), strip.reshape(-1, 3)])
            palette = Image.fromarray(sample[None]).quantize(
                256, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE
            )
        images.append(Image.fromarray(rgb).quantize(palette=palette, dither=Image.Dither.NONE))
    images[0].save(
        out, save_all=True, append_images=images[1:], duration=max(1, round(1000 / fps)), loop=0
    )


def _make_figure(
    scenes: list[_Scene],
    dim: int,
    axes3: tuple[int, int, int | None],
    color: str,
    norm: Normalize,
    pixels: tuple[int, int] | None,
    dpi: int,
    label: str | None = None,
) -> Figure:
    """Figure with one tile per scene, a shared colorbar (``label``, default that of ``color``), artists sized to
    the particles."""
    count = len(scenes)
    nrows, ncols, width, height = _tile_grid(scenes, dim, pixels, dpi)
    fig = Figure(figsize=(width, height), dpi=dpi)
    FigureCanvasAgg(fig)
    right = 1.0 - 1.3 / width
    fig.subplots_adjust(left=0.7 / width, right=right, bottom=0.45 / height, top=1 - 0.45 / height,
                        wspace=0.25, hspace=0.35)
    axs = fig.subplots(nrows, ncols, squeeze=False).ravel()
    cmap = matplotlib.colormaps[COLORS[color][2]]
    faded = dim == 3
    for ax, sc in zip(axs, scenes):
        ax.set_xlim(sc.lo[0], sc.hi[0])
        if dim > 1:
            ax.set_ylim(sc.lo[1], sc.hi[1])
            ax.set_aspect("equal", adjustable="box")
        else:
            ax.set_ylim(-1, 1)
            ax.set_yticks([])
        labels = "xyz"
        ax.set_xlabel(f"{labels[axes3[0]]} (m)")
        if dim > 1:
            ax.set_ylabel(f"{labels[axes3[1]]} (m)")
        ax.tick_params(labelsize=8)
        empty = np.zeros((0, 2))
        for kind, idx, col in (("static", sc.static, STATIC_WALL_COLOR), ("moving", sc.moving, MOVING_WALL_COLOR)):
            if faded and len(idx) > MAX_WALL_POINTS_3D:
                idx = idx[np.linspace(0, len(idx) - 1, MAX_WALL_POINTS_3D).astype(int)]
                if kind == "static":
                    sc.static = idx
                else:
                    sc.moving = idx
            sc.artists[kind] = ax.scatter(empty[:, 0], empty[:, 1], s=1, c=col, linewidths=0,
                                          alpha=0.25 if faded else 1.0, zorder=1)
        sc.artists["fluid"] = ax.scatter(empty[:, 0], empty[:, 1], s=1, c=np.zeros(0), cmap=cmap,
                                         norm=norm, linewidths=0, zorder=2)
        sc.artists["title"] = ax.set_title(sc.name, fontsize=9)
    for ax in axs[count:]:
        ax.set_axis_off()
    cax = fig.add_axes([right + 0.25 / width, 0.15, 0.18 / width, 0.7])
    mappable = scenes[0].artists["fluid"]
    cbar = fig.colorbar(mappable, cax=cax)
    cbar.set_label(label or COLORS[color][1])
    _size_markers(fig, axs, scenes, dim)
    return fig


def _tile_grid(scenes: list[_Scene], dim: int, pixels: tuple[int, int] | None,
               dpi: int) -> tuple[int, int, float, float]:
    """(rows, columns, width, height) of the figure: tiles near the scenes' median aspect ratio, the size in
    inches (``pixels`` if given) rounded to even pixel counts (yuv420p movies need them)."""
    count = len(scenes)
    spans = [np.maximum(sc.hi - sc.lo, 1e-12) for sc in scenes]
    aspect = float(np.median([s[1] / s[0] for s in spans]))
    aspect = min(max(aspect, 0.05), 20.0) if dim > 1 else 0.25
    ncols = min(count, max(1, math.ceil(math.sqrt(count / max(aspect, 1e-3)))))
    nrows = math.ceil(count / ncols)
    if pixels is None:
        tile_w = 6.0 if count == 1 else 4.0
        tile_h = min(max(tile_w * aspect, 1.5), 8.0)
        width, height = tile_w * ncols + 1.4, tile_h * nrows + 0.6 * nrows + 0.3
    else:
        width, height = pixels[0] / dpi, pixels[1] / dpi
    width = 2 * math.ceil(width * dpi / 2) / dpi
    height = 2 * math.ceil(height * dpi / 2) / dpi
    return nrows, ncols, width, height


def _size_markers(fig: Figure, axs, scenes: list[_Scene], dim: int) -> None:
    """Every marker of a tile as large as a particle (diameter 2r in the tile's data units)."""
    fig.canvas.draw()  # applies the aspect ratio, so transData gives the final scale
    for ax, sc in zip(axs, scenes):
        x0, _ = ax.transData.transform((sc.lo[0], sc.lo[1] if dim > 1 else 0.0))
        x1, _ = ax.transData.transform((sc.lo[0] + 2.0 * sc.radius, sc.lo[1] if dim > 1 else 0.0))
        diameter_pt = abs(x1 - x0) * 72.0 / fig.dpi
        area = max(diameter_pt, 0.5) ** 2
        for art in sc.artists.values():
            if hasattr(art, "set_sizes"):
                art.set_sizes([area])


def _update_scene(sc: _Scene, k: int, color: str, axes3: tuple[int, int, int | None]) -> None:
    """Move a scene's artists to global frame k (a stopped scene shows its last frame)."""
    if sc.num_frames == 0:
        sc.artists["title"].set_text(f"{sc.name}  (no frames)")
        return
    t = min(k, sc.num_frames - 1)
    x = np.asarray(sc.group["position"][t])
    for kind in ("static", "moving"):
        idx = getattr(sc, kind)
        if len(idx):
            sc.artists[kind].set_offsets(_project(x[idx], axes3))
    if len(sc.fluid):
        xf = x[_fluid_at(sc, t)]
        c = _colour_values(sc, color, t)
        depth = axes3[2]
        if depth is not None and xf.shape[1] == 3:
            order = np.argsort(xf[:, depth], kind="stable")  # far first, near drawn last
            xf, c = xf[order], c[order]
        sc.artists["fluid"].set_offsets(_project(xf, axes3))
        sc.artists["fluid"].set_array(c)
    title = f"{sc.name}   t = {sc.time[t]:.3f} s"
    if t == sc.num_frames - 1 and sc.status not in ("ok", "running"):  # stopped early
        reason = sc.status if len(sc.status) <= 40 else sc.status[:39] + "…"
        title += f"  [{reason}]"
    sc.artists["title"].set_text(title)
