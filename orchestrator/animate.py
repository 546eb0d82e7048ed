"""``worm-cosim animate``: the crawl drawn from ``results.csv`` alone, as a GIF (or an MP4).

What is drawn, and from which columns (``component.variable``, as the recorder writes them):

* the **body** is the component whose columns include ``x1`` and ``x2``; the number of masses N is
  the longest run ``x1 .. xN`` it recorded (2 for the paper's worm, N for an N-mass body);
* **casings** are boxes centred at ``x_i + (i - 1) body_length`` (mass i sits ``(i - 1) body_length``
  ahead of m1 at rest); ``body_length`` (and the masses, for the distance) come from ``summary.json``
  beside the CSV when it has them, else from the worm_dynamics variable table's start values;
* a casing's **colour** is its friction state: ``stuck_i`` of the body when recorded (blue sliding,
  red stuck), else the friction coefficient ``mu_i`` (of the body, or of whichever component
  recorded it) mapped from its lowest to its highest value in the run; a body that ran the paper's
  friction law (which never reports sticking) uses ``mu_i`` when recorded;
* the **longitudinal actuators** span the gap between neighbouring casings (their current length);
  their height and colour is their inflation: the chamber pressure when recorded (``p_central``
  for N = 2, ``p_central<j>`` or ``p_link<j>`` for link j of an N-mass worm; a ``_meas`` sensor
  column if only that was recorded), else the actuator force (``f_a``, ``f_a<j>``), each scaled to
  the run's largest value;
* the **anchoring actuators** (``p_rear``/``p_front`` for N = 2, ``p_anchor<i>``), when recorded,
  are pads on the casings whose height is their pressure;
* a time stamp, the distance travelled (the body's ``x_cm`` when recorded, else the mass-weighted
  mean of the x_i, from the first animated row), and a camera that follows the worm over a ruler
  in cm.

One frame every ``speed / fps`` simulated seconds from ``start`` to ``stop`` (both included, the
last recorded row at or before each frame time); a missing column is a one-line
:class:`~orchestrator.errors.CosimError` naming the file and what is missing.
"""
from __future__ import annotations

import json
import math
import shutil
import time as _time
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from .errors import CosimError

CASING_FRACTION = 0.4   # casing length along the body, as a fraction of body_length
HEIGHT_FRACTION = 0.3   # casing height, as a fraction of body_length
SLIDING = (0.62, 0.78, 0.93)   # colour of a casing that slides / has the run's lowest mu
STUCK = (0.72, 0.10, 0.12)     # colour of a casing that sticks / has the run's highest mu
DEFLATED = (0.85, 0.85, 0.85)  # actuator at zero pressure (force)
INFLATED = (0.95, 0.55, 0.10)  # actuator at the run's highest pressure (force)
TEXT_MARGIN_IN = (0.3, 0.15)   # the clock (left) and the distance (right): inches in from the side, from the top
TEXT_PT = 8                    # their font size [pt]
UNHINTED = {"text.hinting": "no_hinting"}   # their extents measured as Pillow lays them out


@dataclass
class Crawl:
    """The signals of one run, ready to draw: arrays over the recorded rows (``time``) or (mass, row)."""
    path: Path                 # the results.csv they came from
    body: str                  # the body component
    n: int                     # masses
    time: np.ndarray           # (rows,)
    centres: np.ndarray        # (n, rows) casing centres in the world [m]: x_i + (i - 1) body_length
    friction: np.ndarray       # (n, rows) friction state 0 (sliding / lowest mu) .. 1 (stuck / highest mu)
    friction_source: str       # "stuck" or "mu"
    links: np.ndarray          # (n - 1, rows) inflation of the longitudinal actuators 0..1
    link_source: str           # the columns the inflation came from, e.g. "pneumatics.p_central"
    anchors: Optional[np.ndarray]  # (n, rows) inflation of the anchoring actuators 0..1, or None
    distance: np.ndarray       # (rows,) distance travelled since the first row [m]
    body_length: float         # [m]
    casing_length: float       # [m]
    title: str = ""


@dataclass
class Frame:
    """What one picture shows, in metres (world coordinates along the ground)."""
    time: float                                   # [s]
    distance: float                               # travelled since the first frame [m]
    boxes: List[Tuple[float, float]]              # casings (left, right), rear to front
    friction: List[float]                         # each casing's friction state 0..1
    actuators: List[Tuple[float, float, float]]   # longitudinal actuators (left, right, inflation 0..1)
    anchors: Optional[List[float]]                # anchoring actuators' inflation 0..1, or None
    view: Tuple[float, float]                     # the camera's x range


# ---------------------------------------------------------------- reading and detection
def _by_component(columns: Sequence[str]) -> Dict[str, Dict[str, str]]:
    """``{component: {variable: column}}`` in column order."""
    comps: Dict[str, Dict[str, str]] = {}
    for c in columns:
        comp, dot, var = c.partition(".")
        if dot:
            comps.setdefault(comp, {})[var] = c
    return comps


def detect_body(columns: Sequence[str], path="results.csv") -> Tuple[str, int]:
    """The body component (the first whose columns include x1 and x2) and its number of masses N."""
    comps = _by_component(columns)
    for comp, vars_ in comps.items():
        if "x1" in vars_ and "x2" in vars_:
            n = 2
            while f"x{n + 1}" in vars_:
                n += 1
            return comp, n
    raise CosimError(f"{path}: no body to draw: no component has both an x1 and an x2 column (components: "
                     f"{', '.join(comps) or 'none'})")


def _find(comps, body: str, names: Sequence[str]) -> Optional[str]:
    """The first column holding one of ``names``, looked for in the body first, then in every component
    (a name ``component.variable`` is that column only)."""
    for name in names:
        if "." in name:
            comp, _, var = name.partition(".")
            if comps.get(comp, {}).get(var):
                return comps[comp][var]
            continue
        for comp in [body] + [c for c in comps if c != body]:
            col = comps.get(comp, {}).get(name)
            if col:
                return col
    return None


def _columns_for(comps, body, n_items, candidates) -> Tuple[List[Optional[str]], List[str]]:
    """Per item j = 1..n_items, the column of the first candidate name found; and the names not found."""
    cols = [_find(comps, body, candidates(j)) for j in range(1, n_items + 1)]
    missing = [candidates(j)[0] for j, c in zip(range(1, n_items + 1), cols) if c is None]
    return cols, missing


def link_pressure_names(j: int, n: int) -> List[str]:
    # N > 2: also the module plants of `worm-cosim scenario nseg` (pneumatics<j> drives link j)
    return ["p_central", "p_central_meas"] if n == 2 else [f"p_central{j}", f"p_link{j}", f"p_central{j}_meas",
                                                          f"pneumatics{j}.p_central", f"pneumatics{j}.p_central_meas"]


def link_force_names(j: int, n: int) -> List[str]:
    return ["f_a"] if n == 2 else [f"f_a{j}"]


def anchor_pressure_names(i: int, n: int) -> List[str]:
    if n == 2:
        side = "rear" if i == 1 else "front"
        return [f"p_{side}", f"p_{side}_meas"]
    # the nseg scenarios: mass i < N is anchored by module i's rear chamber, mass N by the head module's front
    module, side = (i, "rear") if i < n else (n - 1, "front")
    return [f"p_anchor{i}", f"p_anchor{i}_meas", f"pneumatics{module}.p_{side}", f"pneumatics{module}.p_{side}_meas"]


def friction_fraction(values: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """A friction signal (stuck 0/1 or a coefficient mu) as 0 (lowest, sliding) .. 1 (highest, stuck)."""
    values = np.asarray(values, dtype=float)
    if not hi > lo:  # one value throughout: a constant coefficient reads as "high" only if it is > 0
        return np.full(values.shape, 1.0 if hi > 0 else 0.0)
    return np.clip((values - lo) / (hi - lo), 0.0, 1.0)


def _blend(a, b, f: float) -> Tuple[float, float, float]:
    f = min(max(float(f), 0.0), 1.0)
    return tuple(x + f * (y - x) for x, y in zip(a, b))


def friction_colour(fraction: float) -> Tuple[float, float, float]:
    """RGB of a casing whose friction state is ``fraction`` (0 sliding / low mu: blue, 1 stuck / high mu: red)."""
    return _blend(SLIDING, STUCK, fraction)


def inflation_colour(fraction: float) -> Tuple[float, float, float]:
    return _blend(DEFLATED, INFLATED, fraction)


def _scaled(rows: np.ndarray) -> np.ndarray:
    """Non-negative signals (pressures, pushing forces) over the run's largest, 0..1."""
    top = float(np.nanmax(rows)) if rows.size else 0.0
    return np.clip(rows / top, 0.0, 1.0) if top > 0 else np.zeros_like(rows)


def _parameters(summary: dict, body: str) -> dict:
    return summary.get("components", {}).get(body, {}).get("parameters", {}) or {}


def _default(name: str) -> float:
    from fmus.worm_dynamics.variables import TABLE

    return float(TABLE[name].start)


def read_crawl(results_dir) -> Crawl:
    """Everything to draw, from ``RESULTS_DIR/results.csv`` (and ``summary.json`` beside it, if any)."""
    from .recorder import Result

    results_dir = Path(results_dir)
    path = results_dir / "results.csv" if results_dir.is_dir() or results_dir.suffix != ".csv" else results_dir
    if not path.is_file():
        raise CosimError(f"{path}: no such file (give the --out folder of a `worm-cosim run`)")
    try:
        res = Result.from_csv(path)
    except json.JSONDecodeError as exc:
        raise CosimError(f"{path.with_name('summary.json')}: not valid JSON ({exc.msg} at line {exc.lineno}); "
                         f"move it away to draw with the default parameters") from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise CosimError(f"{path}: not a numeric results CSV ({str(exc).splitlines()[0]})") from None
    if not res.columns or res.columns[0] != "time":
        raise CosimError(f"{path}: the first column must be 'time' (found {res.columns[0] if res.columns else 'nothing'!r})")
    if res.data.shape[0] < 1:
        raise CosimError(f"{path}: no rows of data")
    body, n = detect_body(res.columns, path)
    comps = _by_component(res.columns)
    params = _parameters(res.summary, body)
    length = float(params.get("body_length", _default("body_length")))
    x = np.array([res[comps[body][f"x{i}"]] for i in range(1, n + 1)])
    centres = x + length * np.arange(n)[:, None]

    # friction: stuck_i of the body (coulomb law), else mu_i from wherever it was recorded
    stuck = [comps[body].get(f"stuck{i}") for i in range(1, n + 1)]
    mu, mu_missing = _columns_for(comps, body, n, lambda i: [f"mu{i}"])
    paper_law = int(params.get("friction_model", 0)) == 1  # the paper's loop never reports sticking
    if all(stuck) and (mu_missing or not paper_law):
        friction, source = (np.array([res[c] for c in stuck]) > 0.5).astype(float), "stuck"
    elif not mu_missing:
        vals = np.array([res[c] for c in mu])
        friction, source = friction_fraction(vals, float(np.nanmin(vals)), float(np.nanmax(vals))), "mu"
    else:
        stuck_missing = [f"stuck{i}" for i, c in enumerate(stuck, 1) if c is None]
        raise CosimError(f"{path}: no friction state to colour the casings: needs {body}.stuck1..stuck{n} or "
                         f"mu1..mu{n} columns (missing: {', '.join(stuck_missing + mu_missing)})")

    # longitudinal actuators: chamber pressure, else force
    cols, missing = _columns_for(comps, body, n - 1, lambda j: link_pressure_names(j, n))
    if missing:
        cols, f_missing = _columns_for(comps, body, n - 1, lambda j: link_force_names(j, n))
        if f_missing:
            raise CosimError(f"{path}: no signal for the actuators' inflation: needs a chamber pressure or a "
                             f"force column for each of the {n - 1} actuator(s) (missing: "
                             f"{', '.join(missing + f_missing)})")
    links = _scaled(np.array([res[c] for c in cols]))
    acols, a_missing = _columns_for(comps, body, n, lambda i: anchor_pressure_names(i, n))
    anchors = None if a_missing else _scaled(np.array([res[c] for c in acols]))

    if "x_cm" in comps[body]:
        cm = res[comps[body]["x_cm"]]
    else:
        m = np.array([float(params.get(f"m{i}", 1.0)) for i in range(1, n + 1)])
        cm = (m[:, None] * x).sum(axis=0) / m.sum()
    # a NaN colour or height would stop matplotlib: it is drawn as 0 (positions are checked in frames())
    friction, links = np.nan_to_num(friction), np.nan_to_num(links)
    anchors = None if anchors is None else np.nan_to_num(anchors)
    return Crawl(path=path, body=body, n=n, time=res.time.copy(), centres=centres, friction=friction,
                 friction_source=source, links=links, link_source=", ".join(cols), anchors=anchors,
                 distance=cm - cm[0], body_length=length, casing_length=CASING_FRACTION * length,
                 title=str(res.summary.get("scenario", "")))


# ---------------------------------------------------------------- frames
def frame_times(t0: float, t1: float, fps: float, speed: float) -> np.ndarray:
    """One frame every ``speed / fps`` simulated seconds from t0 to t1, both included."""
    dt = speed / fps
    count = int(math.floor((t1 - t0) / dt + 1e-9)) + 1
    return t0 + dt * np.arange(count)


def row_at(crawl: Crawl, t: float) -> int:
    """The last recorded row at or before ``t`` (the first row before it starts)."""
    return max(int(np.searchsorted(crawl.time, t, side="right")) - 1, 0)


def view_width(crawl: Crawl, rows: Optional[np.ndarray] = None) -> float:
    """The camera's width: the longest the worm gets over ``rows``, with a margin either side."""
    c = crawl.centres if rows is None else crawl.centres[:, rows]
    span = float(np.max(c[-1] - c[0])) + crawl.casing_length
    return 1.6 * max(span, crawl.casing_length) + 0.5 * crawl.body_length


def frame_geometry(crawl: Crawl, row: int, width: float) -> Frame:
    """The boxes, actuators, colours and camera of recorded row ``row``."""
    half = 0.5 * crawl.casing_length
    c = crawl.centres[:, row]
    boxes = [(float(ci - half), float(ci + half)) for ci in c]
    actuators = [(boxes[j][1], max(boxes[j][1], boxes[j + 1][0]), float(crawl.links[j, row]))
                 for j in range(crawl.n - 1)]
    mid = 0.5 * (boxes[0][0] + boxes[-1][1])
    return Frame(time=float(crawl.time[row]), distance=float(crawl.distance[row]), boxes=boxes,
                 friction=[float(f) for f in crawl.friction[:, row]], actuators=actuators,
                 anchors=None if crawl.anchors is None else [float(a) for a in crawl.anchors[:, row]],
                 view=(mid - 0.5 * width, mid + 0.5 * width))


def frames(crawl: Crawl, fps: float = 20.0, speed: float = 1.0, start: Optional[float] = None,
           stop: Optional[float] = None) -> List[Frame]:
    """The frames of the clip from ``start`` to ``stop`` (default: the whole record)."""
    t_first, t_last = float(crawl.time[0]), float(crawl.time[-1])
    t0 = t_first if start is None else float(start)
    t1 = t_last if stop is None else float(stop)
    if not (t_first <= t0 <= t_last):
        raise CosimError(f"{crawl.path}: --start {t0:g} s is outside the record ({t_first:g} .. {t_last:g} s)")
    if not t1 > t0:
        raise CosimError(f"{crawl.path}: --stop {t1:g} s must be after --start {t0:g} s")
    times = frame_times(t0, min(t1, t_last), fps, speed)
    rows = np.array([row_at(crawl, t) for t in times])
    span = np.arange(rows[0], rows[-1] + 1)
    bad = ~np.isfinite(crawl.centres[:, span])
    if bad.any():
        k = int(np.flatnonzero(bad.any(axis=0))[0])  # the first row with a bad position, and its mass
        i = int(np.flatnonzero(bad[:, k])[0])
        t_bad = float(crawl.time[span[k]])
        raise CosimError(f"{crawl.path}: {crawl.body}.x{i + 1} is not finite at t = {t_bad:g} s (the run diverged "
                         f"there?); animate up to it with --stop")
    width = view_width(crawl, span)
    first = crawl.distance[rows[0]]
    out = []
    for t, r in zip(times, rows):
        f = frame_geometry(crawl, int(r), width)
        f.time = float(t)  # the clip's clock (the row shown is the last at or before it)
        f.distance -= float(first)
        out.append(f)
    return out


# ---------------------------------------------------------------- drawing
def ruler_step(width: float) -> float:
    """Tick spacing of the ruler: 1, 2 or 5 times a power of ten, about six ticks across ``width``."""
    raw = width / 6.0
    mag = 10.0 ** math.floor(math.log10(raw))
    return next(m * mag for m in (1.0, 2.0, 5.0, 10.0) if m * mag >= raw)


class _Scene:
    """The figure, drawn once; each frame redraws only the moving shapes over the static background
    (matplotlib blitting) and writes the changing text with Pillow (matplotlib's text rendering would
    be three quarters of the time of a frame). The clock and the distance are matplotlib texts that are
    never drawn by matplotlib (animated, not in the blit list): they hold the string of the frame, the
    font and the place (``TEXT_MARGIN_IN`` in from the figure's edges), and Pillow writes that string
    on their baseline, in the same font at the same size; so their extents, from matplotlib's renderer,
    say where the text is.
    """

    def __init__(self, crawl: Crawl, width: float, dpi: int, decimals: int = 2):
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.font_manager as fm
        import matplotlib.pyplot as plt
        from matplotlib.collections import LineCollection
        from matplotlib.patches import Rectangle
        from matplotlib.transforms import offset_copy
        from PIL import ImageFont

        self.h = HEIGHT_FRACTION * crawl.body_length
        self.fig, ax = plt.subplots(figsize=(7.2, 2.4), dpi=dpi)
        self.fig.subplots_adjust(left=0.02, right=0.98, bottom=0.2, top=0.98)
        self.ax = ax
        bbox = ax.get_position()
        w_in, h_in = self.fig.get_size_inches()
        y_range = width * (bbox.height * h_in) / (bbox.width * w_in)  # equal scale on both axes
        ax.set_ylim(0.0, y_range)  # the ground is the bottom spine, the ruler under it
        ax.set_xticks([])
        ax.set_yticks([])
        for side in ("left", "right", "top"):
            ax.spines[side].set_visible(False)
        ax.spines["bottom"].set_color("0.35")
        self.fig.text(0.5, 0.01, "position [cm]", ha="center", va="bottom", fontsize=8)
        self.step = ruler_step(width)
        self.tick = 0.04 * y_range
        self.ruler = ax.add_collection(LineCollection([], colors="0.35", lw=0.8))
        self.ruler.set_clip_on(False)  # the ticks hang below the ground, outside the axes
        self.boxes = [ax.add_patch(Rectangle((0, 0), crawl.casing_length, self.h, ec="0.2", lw=0.8))
                      for _ in range(crawl.n)]
        self.links = [ax.add_patch(Rectangle((0, 0), 0, 0, ec="0.35", lw=0.6)) for _ in range(crawl.n - 1)]
        self.pads = ([ax.add_patch(Rectangle((0, self.h), 0.8 * crawl.casing_length, 0, ec="0.35", lw=0.6))
                      for _ in range(crawl.n)] if crawl.anchors is not None else [])
        legend = ("casing: blue slides, red sticks" if crawl.friction_source == "stuck"
                  else "casing: friction coefficient, blue low .. red high")
        legend += "; actuator height: " + ("pressure" if crawl.link_source.split(".")[-1].startswith("p_")
                                           else "force")
        ax.text(0.5, 0.84, (crawl.title + ": " if crawl.title else "") + legend, ha="center", color="0.3",
                transform=ax.transAxes, fontsize=7, va="top")  # under the clock and the distance
        mono = fm.FontProperties(fname=fm.findfont("DejaVu Sans Mono"), size=TEXT_PT)
        mx, my = TEXT_MARGIN_IN
        self.clock, self.distance = (
            self.fig.text(x, 1.0, "", ha=ha, va="top", fontproperties=mono, animated=True,
                          transform=offset_copy(self.fig.transFigure, fig=self.fig, x=dx, y=-my, units="inches"))
            for x, ha, dx in ((0.0, "left", mx), (1.0, "right", -mx)))
        self.start = ax.axvline(float(crawl.centres[0, 0]), color="0.6", lw=0.8, ls="--")
        self.moving = [self.start, self.ruler, *self.links, *self.boxes, *self.pads]
        for a in self.moving:
            a.set_animated(True)
        self.fig.canvas.draw()
        self.background = self.fig.canvas.copy_from_bbox(self.fig.bbox)
        try:   # the size matplotlib gives the texts (Pillow < 10.1 takes whole pixels only)
            self.font = ImageFont.truetype(fm.findfont("DejaVu Sans Mono"), TEXT_PT * dpi / 72)
        except TypeError:
            self.font = ImageFont.truetype(fm.findfont("DejaVu Sans Mono"), round(TEXT_PT * dpi / 72))
        self.small = ImageFont.truetype(fm.findfont("DejaVu Sans"), round(7 * dpi / 72))
        self.height_px = self.fig.canvas.get_width_height()[1]
        self.decimals = decimals
        # the baselines (Pillow's "ls" / "rs" anchors) of the two texts, in Pillow's pixels (y down); the
        # layout of one line of one font has the same descent whatever the string (matplotlib: that of "lp")
        self.clock.set_text(self.clock_text(0.0))
        self.distance.set_text(self.distance_text(0.0))
        r = self.fig.canvas.get_renderer()
        self.text_anchors = []
        with matplotlib.rc_context(UNHINTED):
            for artist, e, x_end in zip((self.clock, self.distance), self.text_extents(), (0, 1)):
                _, _, descent = r.get_text_width_height_descent(artist.get_text(), mono, ismath=False)
                self.text_anchors.append(((e.x0, e.x1)[x_end], self.height_px - (e.y0 + descent)))

    def text_extents(self):
        """The clock's and the distance's boxes ``[clock, distance]`` (display pixels, y up) from
        matplotlib's renderer, laid out unhinted as Pillow lays them out (matplotlib's hinting rounds
        each advance to a whole pixel: 60 px instead of 64 for ``t = 999.99 s`` at 80 dpi)."""
        import matplotlib

        r = self.fig.canvas.get_renderer()
        with matplotlib.rc_context(UNHINTED):
            return [a.get_window_extent(r) for a in (self.clock, self.distance)]

    def clock_text(self, t: float) -> str:
        return f"t = {t:{4 + self.decimals}.{self.decimals}f} s"

    @staticmethod
    def distance_text(d: float) -> str:
        return f"distance {100 * d:+7.2f} cm"

    def draw(self, f: Frame):
        """Frame ``f`` as an RGB PIL image."""
        from PIL import Image, ImageDraw

        h = self.h
        for box, (left, _), fr in zip(self.boxes, f.boxes, f.friction):
            box.set_x(left)
            box.set_facecolor(friction_colour(fr))
        for link, (left, right, infl) in zip(self.links, f.actuators):
            height = h * (0.3 + 0.6 * infl)
            link.set_bounds(left, 0.5 * h - 0.5 * height, right - left, height)
            link.set_facecolor(inflation_colour(infl))
        for pad, (left, right), infl in zip(self.pads, f.boxes, f.anchors or []):
            pad.set_bounds(left + 0.1 * (right - left), h, 0.8 * (right - left), h * (0.05 + 0.35 * infl))
            pad.set_facecolor(inflation_colour(infl))
        lo, hi = f.view
        self.ax.set_xlim(lo, hi)
        minor = 0.2 * self.step * np.arange(math.ceil(5 * lo / self.step), math.floor(5 * hi / self.step) + 1)
        ticks = self.step * np.arange(math.ceil(lo / self.step), math.floor(hi / self.step) + 1)
        self.ruler.set_segments([((x, 0.0), (x, -0.5 * self.tick)) for x in minor]
                                + [((x, 0.0), (x, -self.tick)) for x in ticks])
        canvas = self.fig.canvas
        canvas.restore_region(self.background)
        for a in self.moving:
            self.ax.draw_artist(a)
        image = Image.frombuffer("RGBA", canvas.get_width_height(), canvas.buffer_rgba(), "raw", "RGBA", 0,
                                 1).convert("RGB")
        text = ImageDraw.Draw(image)
        to_px = self.ax.transData.transform
        for x in ticks:
            px, py = to_px((x, -self.tick))
            text.text((px, self.height_px - py + 1), f"{100 * x:.0f}", fill=(0, 0, 0), font=self.small, anchor="mt")
        self.clock.set_text(self.clock_text(f.time))
        self.distance.set_text(self.distance_text(f.distance))
        for artist, xy, anchor in zip((self.clock, self.distance), self.text_anchors, ("ls", "rs")):
            text.text(xy, artist.get_text(), fill=(0, 0, 0), font=self.font, anchor=anchor)
        return image


def _writers():
    """The GIF and MP4 writers (matplotlib's PillowWriter and FFMpegWriter), fed with ready images."""
    from matplotlib.animation import FFMpegWriter, PillowWriter
    from PIL import Image

    class GifWriter(PillowWriter):
        """Keeps frames as palette images (1 byte a pixel, not 3) and hands them to Pillow one by one,
        so a 1500-frame clip is held once, not twice."""

        def add(self, image):
            self._frames.append(image.quantize(colors=128, method=Image.Quantize.FASTOCTREE))

        def finish(self):
            frames, self._frames = self._frames, []

            def rest():
                for i in range(1, len(frames)):
                    im, frames[i] = frames[i], None
                    yield im

            frames[0].save(self.outfile, save_all=True, append_images=rest(), duration=int(1000 / self.fps),
                           loop=0)

    class Mp4Writer(FFMpegWriter):
        def add(self, image):
            self._proc.stdin.write(image.convert("RGBA").tobytes())  # what grab_frame's savefig writes

    return GifWriter, Mp4Writer


def _check_output(out: Path) -> str:
    suffix = out.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise CosimError(f"{out}: the animation is written as .gif or .mp4, not "
                         f"{repr(suffix) if suffix else 'a file without a suffix'}")
    if suffix == ".mp4" and shutil.which("ffmpeg") is None:
        raise CosimError(f"{out}: writing an MP4 needs ffmpeg on PATH, which is not there; install it or "
                         f"write a .gif")
    return suffix


@dataclass
class Animation:
    path: Path
    frames: int
    wall_time_s: float
    n: int
    body: str


def animate(results_dir, out=None, fps: float = 20.0, speed: float = 1.0, start: Optional[float] = None,
            stop: Optional[float] = None, dpi: int = 80) -> Animation:
    """Draw ``RESULTS_DIR/results.csv`` as a clip (default ``RESULTS_DIR/crawl.gif``)."""
    t_start = _time.perf_counter()
    if not (fps > 0 and speed > 0 and math.isfinite(fps) and math.isfinite(speed)):
        raise CosimError(f"--fps ({fps:g}) and --speed ({speed:g}) must be finite numbers > 0")
    crawl = read_crawl(results_dir)
    out = Path(out) if out is not None else crawl.path.parent / "crawl.gif"
    suffix = _check_output(out)   # before drawing: a wrong suffix or no ffmpeg costs nothing
    clip = frames(crawl, fps, speed, start, stop)
    # a clock fine enough to tick every frame (Pillow merges identical frames into one)
    decimals = max(2, math.ceil(-math.log10(speed / fps) - 1e-9))
    scene = _Scene(crawl, clip[0].view[1] - clip[0].view[0], dpi, decimals)
    out.parent.mkdir(parents=True, exist_ok=True)
    import matplotlib.pyplot as plt

    gif_writer, mp4_writer = _writers()
    writer = gif_writer(fps=fps) if suffix == ".gif" else mp4_writer(
        fps=fps, codec="libx264", extra_args=["-pix_fmt", "yuv420p"])
    try:
        with writer.saving(scene.fig, str(out), dpi):
            for f in clip:
                writer.add(scene.draw(f))
    finally:
        plt.close(scene.fig)
    return Animation(path=out, frames=len(clip), wall_time_s=_time.perf_counter() - t_start, n=crawl.n,
                     body=crawl.body)


def crawl_gif(results_dir, **clip) -> Tuple[Optional[Animation], str]:
    """``RESULTS_DIR/crawl.gif`` for a job that must not fail on it (the paper job, ``[analysis] animate``):
    ``(the animation, "")``, or ``(None, why not)`` when it cannot be drawn or written."""
    try:
        return animate(results_dir, Path(results_dir) / "crawl.gif", **clip), ""
    except (CosimError, OSError) as exc:
        return None, str(exc)
