"""Rendering of SAG-MCS frames (PNG) and episodes (GIF) (DESIGN §1.8).

    env = make_env("paper", seed=0)
    obs, info = env.reset()
    rec = EpisodeRecorder(env)
    rec.record(info)
    for _ in range(env.cfg.episode_length):
        obs, reward, terminated, truncated, info = env.step(actions)
        rec.record(info)
    rec.save("runs/episode.gif")

A frame shows one env of the batch: obstacle cells (grey), PoIs coloured by their data d(k)
(solid when covered this step, hollow and faded otherwise), charging stations (stars with a faint
R_charge disc), UAVs (triangles with their R_cov disc and a battery bar, green → red), the
communication links of this step (thin lines, only when the step's ``info`` is given) and a title
with t and the running metrics.

The static part of a frame (axes, key, colour bar, obstacles) is drawn once per world and reused
(matplotlib blitting), so frames of one episode cost ~20 ms each at the paper preset.

Only the object-oriented matplotlib API is used (``Figure`` + ``FigureCanvasAgg``); pyplot and the
global backend are never touched, so rendering is safe inside servers, tests and worker processes.
"""

from __future__ import annotations

import os
import threading
import weakref
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from sagmcs.files import atomic_write

# Figure layout, in inches; the dpi scales the whole picture to ``size_px``.
_FIG_IN = 6.4
_AX_LEFT, _AX_BOTTOM, _AX_SIZE = 0.62, 0.98, 4.72
_CBAR_GAP, _CBAR_W = 0.14, 0.13

_OBSTACLE_RGBA = (0.42, 0.42, 0.45, 1.0)
_BACKGROUND = "#fbfbf8"
_UAV_COLOR = "#1f5fbf"
_UAV_DRAINED = "#9a9a9a"
_STATION_COLOR = "#d9480f"
_LINK_COLOR = "#2b8a3e"
_POI_CMAP = "viridis"
_BATTERY_COLORS = ("#e03131", "#f08c00", "#fab005", "#37b24d")  # empty → full


def render_frame(env, info: dict | None = None, index: int = 0, size_px: int = 640) -> np.ndarray:
    """An (H, W, 3) uint8 RGB picture of env ``index`` of a (reset) :class:`SagMcsEnv`.

    ``info`` is the dict returned by the ``reset``/``step`` that produced the current state: with
    it the frame shows that step's coverage mask, communication links, collisions and charging;
    without it coverage is recomputed from the positions (within R_cov of a UAV with charge) and no
    links are drawn. The frame is ``size_px`` × ``size_px`` pixels."""
    size_px = int(size_px)
    if size_px < 64:
        raise ValueError(f"size_px: expected an integer >= 64, got {size_px}")
    index = _check_index(env, index)
    return _shared_canvas().render(env.world, _snapshot(env, info, index), size_px)


def save_png(frame: np.ndarray, path: str | os.PathLike) -> Path:
    """Write one RGB frame as a PNG, atomically (temp file in the same folder, then rename)."""
    from PIL import Image

    image = Image.fromarray(_check_frame(frame, "frame"))
    return atomic_write(path, lambda f: image.save(f, format="PNG"))


def save_gif(frames: Sequence[np.ndarray] | Iterable[np.ndarray], path: str | os.PathLike,
             fps: float = 8) -> Path:
    """Write frames as an animated GIF that loops forever, atomically.

    GIF stores frame delays in 1/100 s, so 1000/fps ms is rounded to 10 ms steps on disk.
    Each frame gets its own adaptive 256-colour palette. Pillow merges consecutive frames that are
    pixel-identical into one longer frame, so the file can hold fewer frames than were given when
    some repeat (frames of successive steps always differ: the title shows t)."""
    from PIL import Image

    fps = float(fps)
    if not np.isfinite(fps) or fps <= 0:
        raise ValueError(f"fps: expected a positive number, got {fps}")
    arrays = [_check_frame(f, f"frames[{i}]") for i, f in enumerate(frames)]
    if not arrays:
        raise ValueError("frames: expected at least one frame, got none")
    shape = arrays[0].shape
    for i, a in enumerate(arrays):
        if a.shape != shape:
            raise ValueError(f"frames[{i}]: expected shape {shape} like frames[0], got {a.shape}")
    images = [Image.fromarray(a).quantize(256, method=Image.Quantize.MEDIANCUT,
                                          dither=Image.Dither.NONE) for a in arrays]
    duration = max(int(round(1000.0 / fps)), 10)

    def write(f):
        images[0].save(f, format="GIF", save_all=True, append_images=images[1:],
                       duration=duration, loop=0, disposal=1, optimize=False)

    return atomic_write(path, write)


class EpisodeRecorder:
    """Collects frames of env ``index`` during a rollout and writes them as a GIF.

    Call :meth:`record` with the ``info`` of ``reset()`` and of every ``step()``; a frame is kept
    when ``t % every == 0`` and always at the last step of the episode."""

    def __init__(self, env, index: int = 0, every: int = 1, size_px: int = 640, fps: float = 8):
        if int(every) != every or every < 1:
            raise ValueError(f"every: expected an integer >= 1, got {every!r}")
        if int(size_px) < 64:
            raise ValueError(f"size_px: expected an integer >= 64, got {size_px}")
        _check_index(env, index)
        if not np.isfinite(float(fps)) or fps <= 0:
            raise ValueError(f"fps: expected a positive number, got {fps!r}")
        self.env = env
        self.index = int(index)
        self.every = int(every)
        self.size_px = int(size_px)
        self.fps = fps
        self.frames: list[np.ndarray] = []
        self._canvas = _FrameCanvas()     # own figure: recording never fights other renders

    def record(self, info: dict | None = None) -> bool:
        """Render the env's current state (if due); True when a frame was appended."""
        t = self.env.state.t
        if t % self.every != 0 and t < self.env.cfg.episode_length:
            return False
        snap = _snapshot(self.env, info, self.index)
        self.frames.append(self._canvas.render(self.env.world, snap, self.size_px))
        return True

    def clear(self) -> None:
        self.frames.clear()

    def __len__(self) -> int:
        return len(self.frames)

    def save(self, path: str | os.PathLike) -> Path:
        """Write the recorded frames as a looping GIF."""
        if not self.frames:
            raise ValueError("EpisodeRecorder.save: no frames recorded; call record(info) first")
        return save_gif(self.frames, path, fps=self.fps)


# ---------------------------------------------------------------------------------- internals

def _check_index(env, index) -> int:
    if int(index) != index or not 0 <= index < env.num_envs:
        raise ValueError(f"index: expected an env index in 0..{env.num_envs - 1}, got {index!r}")
    return int(index)


def _check_frame(frame, name: str) -> np.ndarray:
    arr = np.asarray(frame)
    if arr.ndim != 3 or arr.shape[2] != 3 or arr.shape[0] < 1 or arr.shape[1] < 1:
        raise ValueError(f"{name}: expected an (H, W, 3) RGB array, got shape {arr.shape}")
    if arr.dtype != np.uint8:
        raise ValueError(f"{name}: expected dtype uint8, got {arr.dtype}")
    return np.ascontiguousarray(arr)


def _snapshot(env, info: dict | None, e: int) -> dict:
    """Everything the frame shows, as plain arrays of env ``e``."""
    cfg, world, state = env.cfg, env.world, env.state
    uav_xy = np.asarray(state.uav_xy[e], dtype=np.float64)
    battery = np.asarray(state.battery[e], dtype=np.float64)
    poi_xy = np.asarray(world.poi_xy[e], dtype=np.float64)
    U = len(uav_xy)
    if info is not None and "covered" in info:
        covered = np.asarray(info["covered"][e], dtype=bool)
    else:
        d2 = ((uav_xy[:, None, :] - poi_xy[None, :, :]) ** 2).sum(-1)
        covered = ((d2 <= cfg.r_cov ** 2) & (battery > 0)[:, None]).any(0)
    links = None
    if info is not None and "adjacency" in info:
        adj = np.asarray(info["adjacency"][e], dtype=bool)
        i, j = np.nonzero(np.triu(adj, 1))
        links = np.stack([uav_xy[i], uav_xy[j]], axis=1)            # (n, 2, 2)
    flag = lambda key: (np.asarray(info[key][e], dtype=bool)       # noqa: E731
                        if info is not None and key in info else np.zeros(U, dtype=bool))
    metrics = None
    if state.t >= 1:
        try:
            raw = env.metrics()
            metrics = {k: float(np.asarray(raw.get(k, np.nan))[e])
                       for k in ("coverage", "fairness", "energy", "cfe", "reward")}
        except (ValueError, AttributeError, IndexError):
            metrics = None
    return {
        "L": int(cfg.map_size), "r_cov": float(cfg.r_cov), "r_charge": float(cfg.r_charge),
        "T": int(cfg.episode_length), "t": int(state.t),
        "grid": np.asarray(world.obstacle_grid[e], dtype=bool),
        "poi_xy": poi_xy, "poi_data": np.asarray(world.poi_data[e], dtype=np.float64),
        "covered": covered, "station_xy": np.asarray(world.station_xy[e], dtype=np.float64),
        "uav_xy": uav_xy, "battery": np.clip(battery, 0.0, 1.0), "links": links,
        "collision": flag("collision"), "charging": flag("charging"), "metrics": metrics,
        "env_index": e,
    }


_local = threading.local()


def _shared_canvas() -> "_FrameCanvas":
    """One cached canvas per thread (matplotlib artists are not thread-safe)."""
    canvas = getattr(_local, "canvas", None)
    if canvas is None:
        canvas = _local.canvas = _FrameCanvas()
    return canvas


class _FrameCanvas:
    """A Figure whose static part (axes, ticks, labels, key, colour bar, obstacles, station discs)
    is drawn once per (world, env index, size) and kept as a pixel background; each frame restores
    that background and draws only the dynamic artists on top (matplotlib blitting)."""

    def __init__(self):
        self._key = None
        self._fig = None

    def render(self, world, s: dict, size_px: int) -> np.ndarray:
        key = self._key
        if (key is None or key[0]() is not world or key[1] != s["env_index"] or key[2] != size_px
                or key[3] != s["L"]):
            self._build(s, size_px)
            self._key = (weakref.ref(world), s["env_index"], size_px, s["L"])
        canvas = self._canvas
        canvas.restore_region(self._background)
        renderer = canvas.get_renderer()
        artists = self._dynamic(s)
        try:
            for artist in artists:
                artist.draw(renderer)
            for spine in self._ax.spines.values():
                spine.draw(renderer)
        finally:
            for artist in artists:
                artist.remove()
        buf = np.asarray(canvas.buffer_rgba())
        out = np.array(buf[..., :3], dtype=np.uint8, copy=True)
        if out.shape[:2] != (size_px, size_px):     # float dpi rounding: pad/crop to the size
            fixed = np.full((size_px, size_px, 3), 255, dtype=np.uint8)
            h, w = min(size_px, out.shape[0]), min(size_px, out.shape[1])
            fixed[:h, :w] = out[:h, :w]
            out = fixed
        return out

    # ------------------------------------------------------------------ static part
    def _build(self, s: dict, size_px: int) -> None:
        import matplotlib
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.collections import EllipseCollection
        from matplotlib.colors import ListedColormap, Normalize
        from matplotlib.figure import Figure
        from matplotlib.lines import Line2D

        L = s["L"]
        fig = Figure(figsize=(_FIG_IN, _FIG_IN), dpi=size_px / _FIG_IN, facecolor="white")
        canvas = FigureCanvasAgg(fig)
        ax = fig.add_axes((_AX_LEFT / _FIG_IN, _AX_BOTTOM / _FIG_IN, _AX_SIZE / _FIG_IN,
                           _AX_SIZE / _FIG_IN))
        ax.set_facecolor(_BACKGROUND)
        ax.set_xlim(0, L)
        ax.set_ylim(0, L)
        ax.set_autoscale_on(False)
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel("x (cells)", fontsize=9, labelpad=2)
        ax.set_ylabel("y (cells)", fontsize=9, labelpad=2)
        ax.tick_params(labelsize=8, length=3, pad=2)

        # Obstacles: the grid is indexed [x, y]; imshow wants [row = y, column = x].
        rgba = np.zeros((L, L, 4), dtype=np.float32)
        rgba[s["grid"].T] = _OBSTACLE_RGBA
        ax.imshow(rgba, origin="lower", extent=(0, L, 0, L), interpolation="nearest", zorder=1)

        # Faint R_charge disc around each station (the star itself is drawn per frame, above PoIs).
        st = s["station_xy"]
        dc = np.full(len(st), 2 * s["r_charge"])
        ax.add_collection(EllipseCollection(
            dc, dc, np.zeros(len(st)), units="xy", offsets=st, offset_transform=ax.transData,
            facecolors=(0.85, 0.28, 0.06, 0.14), edgecolors=(0.85, 0.28, 0.06, 0.6),
            linewidths=0.8, linestyles="--", zorder=2), autolim=False)

        # PoI colours: d(k) over this world's range, on a colour map without its palest end.
        data = s["poi_data"]
        lo, hi = (float(data.min()), float(data.max())) if len(data) else (0.0, 1.0)
        if hi - lo < 1e-9:
            lo, hi = lo - 0.5, hi + 0.5
        self._norm = Normalize(vmin=lo, vmax=hi)
        base = matplotlib.colormaps[_POI_CMAP]
        self._cmap = ListedColormap(base(np.linspace(0.0, 0.88, 256)), name="poi")

        cax = fig.add_axes(((_AX_LEFT + _AX_SIZE + _CBAR_GAP) / _FIG_IN, _AX_BOTTOM / _FIG_IN,
                            _CBAR_W / _FIG_IN, _AX_SIZE / _FIG_IN))
        cax.imshow(np.linspace(0.0, 1.0, 128)[:, None], origin="lower", aspect="auto",
                   cmap=self._cmap, extent=(0, 1, lo, hi))
        cax.set_xticks([])
        cax.yaxis.tick_right()
        cax.yaxis.set_label_position("right")
        cax.tick_params(labelsize=7, length=2, pad=1)
        cax.set_ylabel("PoI data d(k)", fontsize=8, labelpad=2)

        mid = self._cmap(0.6)
        handles = [
            Line2D([], [], ls="", marker="^", ms=7, mfc=_UAV_COLOR, mec="white",
                   label="UAV + R_cov"),
            Line2D([], [], ls="", marker="*", ms=10, mfc=_STATION_COLOR, mec="white",
                   label="station"),
            Line2D([], [], ls="", marker="o", ms=5, mfc=mid, mec="black", mew=0.4,
                   label="PoI covered"),
            Line2D([], [], ls="", marker="o", ms=5, mfc="none", mec=mid, alpha=0.7,
                   label="PoI not covered"),
            Line2D([], [], color=_LINK_COLOR, lw=1, label="comm link"),
            Line2D([], [], ls="", marker="s", ms=6, mfc=_OBSTACLE_RGBA, mec="none",
                   label="obstacle"),
        ]
        fig.legend(handles=handles, loc="lower center", bbox_to_anchor=(0.5, 0.025), ncol=6,
                   fontsize=7, frameon=False, handlelength=1.2, handletextpad=0.4,
                   columnspacing=1.0)

        canvas.draw()
        self._fig, self._canvas, self._ax = fig, canvas, ax
        self._background = canvas.copy_from_bbox(fig.bbox)

    # ------------------------------------------------------------------ dynamic part
    def _dynamic(self, s: dict) -> list:
        """Create this frame's artists (in drawing order); the caller draws and removes them."""
        import matplotlib.colors as mcolors
        from matplotlib.collections import EllipseCollection, LineCollection, PolyCollection

        fig, ax, L = self._fig, self._ax, s["L"]
        out = []
        uav = s["uav_xy"]
        U = len(uav)
        live = s["battery"] > 0

        # UAV coverage discs (grey for drained UAVs, which cover nothing).
        dd = np.full(U, 2 * s["r_cov"])
        face = np.where(live[:, None], [[0.12, 0.37, 0.75, 0.07]], [[0.5, 0.5, 0.5, 0.05]])
        edge = np.where(live[:, None], [[0.12, 0.37, 0.75, 0.45]], [[0.5, 0.5, 0.5, 0.35]])
        out.append(ax.add_collection(EllipseCollection(
            dd, dd, np.zeros(U), units="xy", offsets=uav, offset_transform=ax.transData,
            facecolors=face, edgecolors=edge, linewidths=0.7, zorder=3), autolim=False))

        # Communication links of this step.
        if s["links"] is not None and len(s["links"]):
            out.append(ax.add_collection(LineCollection(
                s["links"], colors=_LINK_COLOR, linewidths=0.8, alpha=0.8, zorder=4),
                autolim=False))

        # PoIs coloured by d(k): solid when covered, hollow and faded otherwise.
        cov, pxy = s["covered"], s["poi_xy"]
        colors = self._cmap(self._norm(s["poi_data"]))
        area = 16.0 if L >= 120 else 22.0
        if (~cov).any():
            faded = colors[~cov].copy()
            faded[:, 3] = 0.6
            out.append(ax.scatter(pxy[~cov, 0], pxy[~cov, 1], s=area, facecolors="none",
                                  edgecolors=faded, linewidths=0.9, zorder=5))
        if cov.any():
            out.append(ax.scatter(pxy[cov, 0], pxy[cov, 1], s=area * 1.3, c=colors[cov],
                                  edgecolors="black", linewidths=0.35, zorder=6))

        st = s["station_xy"]
        out.append(ax.scatter(st[:, 0], st[:, 1], s=150, marker="*", c=_STATION_COLOR,
                              edgecolors="white", linewidths=0.8, zorder=7))

        # UAVs: blue triangles, grey when drained, gold rim while charging, red cross on collision.
        ufac = np.where(live[:, None], mcolors.to_rgba_array(_UAV_COLOR),
                        mcolors.to_rgba_array(_UAV_DRAINED))
        uedg = np.where(s["charging"][:, None], mcolors.to_rgba_array("#f59f00"),
                        mcolors.to_rgba_array("white"))
        out.append(ax.scatter(uav[:, 0], uav[:, 1], s=46, marker="^", c=ufac, edgecolors=uedg,
                              linewidths=np.where(s["charging"], 1.6, 0.7), zorder=8))
        if s["collision"].any():
            hit = uav[s["collision"]]
            out.append(ax.scatter(hit[:, 0], hit[:, 1], s=60, marker="x", c="#e03131",
                                  linewidths=1.6, zorder=9))

        # Battery bars right of each UAV: dark frame, fill of height φ coloured green → red.
        bw, bh = 0.014 * L, 0.055 * L
        x0 = uav[:, 0] + 0.022 * L
        y0 = uav[:, 1] - 0.5 * bh
        bcolors = _battery_cmap()(0.05 + 0.9 * s["battery"])
        out.append(ax.add_collection(PolyCollection(
            _rects(x0, y0, bw, np.full(U, bh)), facecolors=(1, 1, 1, 0.85),
            edgecolors=(0.15, 0.15, 0.15, 0.9), linewidths=0.5, zorder=10), autolim=False))
        out.append(ax.add_collection(PolyCollection(
            _rects(x0, y0, bw, bh * s["battery"]), facecolors=bcolors, edgecolors="none",
            zorder=11), autolim=False))

        # Title: t, what is covered now, and the running metrics.
        cov_n, m = int(cov.sum()), s["metrics"]
        out.append(fig.text(
            0.5, (_AX_BOTTOM + _AX_SIZE + 0.42) / _FIG_IN,
            f"SAG-MCS  env {s['env_index']}   t = {s['t']}/{s['T']}   "
            f"PoIs covered now {cov_n}/{len(cov)}   active UAVs {int(live.sum())}/{U}",
            ha="center", va="bottom", fontsize=9.5, weight="bold"))
        if m is not None:
            line = (f"coverage {m['coverage']:.3f}   fairness {m['fairness']:.3f}   "
                    f"energy {m['energy']:.3f}   CFE {m['cfe']:.3f}   reward {m['reward']:.1f}")
        else:
            line = "running metrics start at t = 1"
        out.append(fig.text(0.5, (_AX_BOTTOM + _AX_SIZE + 0.14) / _FIG_IN, line, ha="center",
                            va="bottom", fontsize=8.5, color="#333333"))
        return out


def _battery_cmap():
    cmap = getattr(_battery_cmap, "cached", None)
    if cmap is None:
        from matplotlib.colors import LinearSegmentedColormap
        cmap = _battery_cmap.cached = LinearSegmentedColormap.from_list("battery", _BATTERY_COLORS)
    return cmap


def _rects(x0: np.ndarray, y0: np.ndarray, w: float, h: np.ndarray) -> np.ndarray:
    """(n, 4, 2) corner arrays of axis-aligned rectangles."""
    x1 = x0 + w
    y1 = y0 + h
    return np.stack([np.stack([x0, y0], -1), np.stack([x1, y0], -1),
                     np.stack([x1, y1], -1), np.stack([x0, y1], -1)], axis=1)
