"""Landings you can watch: one flight drawn frame by frame to an MP4 or a GIF.

A flight comes from an evaluation's ``trajectories.npz`` + ``results.json``
(:func:`flight_from_results`) or is flown here, on a seeded Table-2 case, by a named controller
or a policy file (:func:`fly`, the same cases and flights as ``rocketland evaluate --seed S``).
:func:`write_animation` draws it with Matplotlib (Agg) and encodes it with imageio: MP4
(H.264) through the ffmpeg of the imageio-ffmpeg wheel, GIF through Pillow.

Each frame: the 3-D trajectory so far (its ground track dashed), the rocket body as a
cylinder at its true attitude, the plume (length proportional to thrust, pointed opposite the
thrust, so it swings with the gimbal), the landing zone (C1's +-10 m square and the +-5 m one);
a telemetry panel (time, altitude, speed, thrust and throttle, gimbal angles, propellant,
attitude); a top view of the pad with the ground track; at the end, C1 met or missed and why.

Drawing choices: the axes keep the trajectory's true proportions in each direction, but a
2,500 m descent is ~60 rocket lengths, so the rocket and its plume are drawn enlarged (the
factor is on the frame), as a glyph whose shape and attitude are true on screen whatever the
axes' scales. The model's reference point (the centre of mass, which meets y = 0 at touchdown)
is drawn at the nozzle, so the enlarged body stands on the pad instead of through it.
Frames can be decimated (``stride``: one frame every ``stride`` control periods); the frame
shows the flight time and the playback speed (``stride * dt * fps`` x real time).
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rocketland.plots import EULER, MASS, POS, VEL

FORMATS = (".mp4", ".gif")
FPS_RANGE = (1, 60)
STRIDE_RANGE = (1, 100)
SIZE_RANGE = (160, 1920)
HOLD_RANGE = (0.0, 10.0)
DEFAULT_SIZE = (800, 450)


@dataclass
class Flight:
    """One landing: ``state`` [T, 13] as in ``trajectories.npz`` (position, velocity,
    euler_deg, angular_velocity, mass), ``action`` [T, 3] (row i applied from state i to
    i + 1; the last row NaN), ``record`` the episode's results.json entry."""

    name: str
    case: int
    seed: int | None
    time: np.ndarray
    state: np.ndarray
    action: np.ndarray
    record: dict[str, Any]
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    source: str = ""

    @property
    def config(self):
        from rocketland.envs import LandingConfig

        return LandingConfig.from_kwargs(**dict(self.env_kwargs))


# ---------------------------------------------------------------------------------------------
# where a flight comes from

def flight_from_results(results_dir: str | Path, case: int, controller: str | None = None) -> Flight:
    """Case ``case`` of ``controller`` (the only one when omitted) from ``rocketland evaluate``'s
    output directory."""
    results_dir = Path(results_dir)
    json_path, npz_path = results_dir / "results.json", results_dir / "trajectories.npz"
    for p in (json_path, npz_path):
        if not p.exists():
            raise FileNotFoundError(f"--results: {p} does not exist (write it with `rocketland evaluate --out "
                                    f"{results_dir}`)")
    try:
        results = json.loads(json_path.read_text())
        controllers = results["controllers"]
    except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError) as exc:
        raise ValueError(f"--results: {json_path} is not a rocketland results file: {exc}") from exc
    names = list(controllers)
    if controller is None:
        if len(names) != 1:
            raise ValueError(f"--results {results_dir} holds {len(names)} controllers; pick one with "
                             f"--controller (one of: {', '.join(names)})")
        controller = names[0]
    if controller not in controllers:
        raise ValueError(f"--controller {controller!r} is not in {json_path}; allowed: {', '.join(names)}")
    entry = controllers[controller]
    episodes = entry.get("episodes") or []
    _check_case(case, len(episodes))
    try:
        with np.load(npz_path, allow_pickle=False) as data:
            offsets = data[f"{controller}.offsets"]
            lo, hi = int(offsets[case]), int(offsets[case + 1])
            time = data[f"{controller}.time"][lo:hi]
            state = data[f"{controller}.state"][lo:hi]
            action = data[f"{controller}.action"][lo:hi]
    except KeyError as exc:
        raise ValueError(f"--results: {npz_path} lacks the trajectories of {controller!r}: {exc}") from exc
    except (OSError, ValueError, IndexError) as exc:
        raise ValueError(f"--results: {npz_path} is not readable (truncated or corrupted?): {exc}") from exc
    if len(time) < 2 or state.shape != (len(time), 13) or action.shape != (len(time), 3):
        raise ValueError(f"--results: {npz_path} has a malformed trajectory for {controller!r} case {case}")
    return Flight(controller, case, results.get("seed"), time, state, action, episodes[case],
                  dict(entry.get("env_kwargs") or {}), str(results_dir))


def _check_case(case: int, n: int) -> None:
    if not isinstance(case, int) or not 0 <= case < n:
        raise ValueError(f"--case must be an integer in [0, {n - 1}], got {case!r}")


def fly(controller: str | None = None, policy: str | Path | None = None, case: int = 0, seed: int = 0) -> Flight:
    """Fly case ``case`` of ``evaluation_cases(case + 1, seed)`` (the same start as in
    ``rocketland evaluate --seed SEED``) with a named controller or a policy file."""
    from rocketland import evaluation

    if (controller is None) == (policy is None):
        raise ValueError("give one of --controller NAME or --policy PATH (or --results DIR)")
    if not isinstance(case, int) or not 0 <= case < 100_000:
        raise ValueError(f"--case must be an integer in [0, 99999], got {case!r}")
    if not isinstance(seed, int) or seed < 0:
        raise ValueError(f"--seed must be an integer >= 0, got {seed!r}")
    c = evaluation.make_controller(controller) if controller else evaluation.load_policy_controller(policy)
    start = evaluation.evaluation_cases(case + 1, seed)[case]
    episode = evaluation.run_episode(c, start)
    t = episode.trajectory
    action = np.vstack([t["action"], np.full((1, 3), np.nan)])
    return Flight(c.name, case, seed, t["time"], t["state"], action, episode.record,
                  dict(c.env_kwargs), getattr(c, "source", ""))


# ---------------------------------------------------------------------------------------------
# frames

def frame_indices(n_states: int, stride: int) -> list[int]:
    """The states drawn: every ``stride``-th from the first, and always the last."""
    idx = list(range(0, n_states, stride))
    if idx[-1] != n_states - 1:
        idx.append(n_states - 1)
    return idx


def _body_axes(euler_deg: np.ndarray) -> np.ndarray:
    """Body axes in launch coordinates, as columns [x_b (to the tail), y_b, z_b]."""
    from rocketland.physics.frames import euler_to_matrix

    phi, psi, gamma = np.radians(euler_deg)
    return euler_to_matrix(phi, psi, gamma).T  # C_ob^T: body -> launch


def _ring(center, axis, u, v, radius, n):
    ang = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    return center + radius * (np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * v)


class Renderer:
    """Draws frames of one flight on one reused Matplotlib figure (Agg)."""

    SEGMENTS = 16

    def __init__(self, flight: Flight, size: tuple[int, int] = DEFAULT_SIZE, fps: int = 10, stride: int = 1):
        import matplotlib

        matplotlib.use("Agg", force=False)
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
        from mpl_toolkits.mplot3d.art3d import Poly3DCollection

        self.flight, self.size = flight, size
        cfg = flight.config
        self.vehicle, self.success = cfg.vehicle, cfg.success
        self.dt = float(np.median(np.diff(flight.time))) if len(flight.time) > 1 else cfg.dt
        self.playback = stride * cfg.dt * fps
        w, h = size
        scale = h / 450.0  # fonts follow the frame height
        self.fig = Figure(figsize=(w / 100, h / 100), dpi=100, facecolor="white")
        self.canvas = FigureCanvasAgg(self.fig)
        s = flight.state
        pos = s[:, POS]
        # axes: true proportions within each direction; (x, z) horizontal, y up
        self.span = max(60.0, 1.15 * float(np.max(np.abs(pos[:, [0, 2]]))))
        self.height = max(100.0, 1.05 * float(np.max(pos[:, 1])))
        self.box = (1.0, 1.0, 1.45)
        ax = self.fig.add_axes([0.0, 0.05, 0.6, 0.85], projection="3d", computed_zorder=False)
        ax.set_xlim(-self.span, self.span)
        ax.set_ylim(-self.span, self.span)
        ax.set_zlim(0, self.height)
        ax.set_box_aspect(self.box, zoom=1.05)
        ax.view_init(elev=14, azim=-62)
        fs = max(6.0, 7.5 * scale)
        ax.set_xlabel("x [m]", fontsize=fs, labelpad=-2)
        ax.set_ylabel("z [m]", fontsize=fs, labelpad=-2)
        ax.set_zlabel("y (up) [m]", fontsize=fs, labelpad=-2)
        ax.tick_params(labelsize=fs * 0.85, pad=0)
        from matplotlib.ticker import MaxNLocator

        for axis in (ax.xaxis, ax.yaxis):
            axis.set_major_locator(MaxNLocator(4))
        self.ax = ax
        # data metres per box unit in each plotted direction (x, z, y): a glyph offset d is
        # drawn as d * (unit / unit_x) so its shape is true on screen
        units = np.array([2 * self.span / self.box[0], 2 * self.span / self.box[1], self.height / self.box[2]])
        self.glyph = units / units[0]
        # enlarge the rocket so it is ~15 % of the box height
        self.enlarge = max(1.0, 0.15 * self.height / self.glyph[2] / self.vehicle.length)
        zone, strict = self.success.zone_half_width, self.success.zone_half_width_strict
        for half, style in ((zone, "-"), (strict, ":")):
            sq = np.array([[-half, -half], [half, -half], [half, half], [-half, half], [-half, -half]])
            ax.plot(sq[:, 0], sq[:, 1], np.zeros(5), color="tab:green", lw=1.2, ls=style, zorder=1)
        (self.track,) = ax.plot([], [], [], color="tab:blue", lw=1.2, zorder=2)
        (self.shadow,) = ax.plot([], [], [], color="0.55", lw=0.8, ls="--", zorder=1)
        self.body = Poly3DCollection([], edgecolor="none", zorder=4)
        self.plume = Poly3DCollection([], facecolor=(1.0, 0.55, 0.1, 0.85), edgecolor="none", zorder=3)
        ax.add_collection3d(self.plume)
        ax.add_collection3d(self.body)
        title = f"{flight.name}, case {flight.case}" + (f" (seed {flight.seed})" if flight.seed is not None else "")
        self.fig.text(0.02, 0.965, title, fontsize=fs * 1.35, weight="bold", va="top")
        self.fig.text(0.02, 0.915, f"rocket and plume drawn x{self.enlarge:.0f}, true attitude",
                      fontsize=fs, color="0.35", va="top")
        # telemetry
        self.telemetry = self.fig.text(0.615, 0.965, "", fontsize=fs * 1.15, family="monospace", va="top")
        self.verdict = self.fig.text(0.80, 0.025, "", fontsize=fs * 1.1, ha="center", va="bottom",
                                     bbox={"boxstyle": "round,pad=0.35", "fc": "white", "ec": "0.5"})
        self.verdict.set_visible(False)
        # pad, top view
        pad = self.fig.add_axes([0.715, 0.2, 0.23, 0.33])
        lim = max(25.0, 2.5 * zone)
        for half, style in ((zone, "-"), (strict, ":")):
            pad.plot([-half, half, half, -half, -half], [-half, -half, half, half, -half], color="tab:green",
                     lw=1.2, ls=style)
        pad.set_xlim(-lim, lim)
        pad.set_ylim(-lim, lim)
        pad.set_aspect("equal")
        pad.set_xlabel("x [m]", fontsize=fs, labelpad=0)
        pad.set_ylabel("z [m]", fontsize=fs, labelpad=0)
        pad.tick_params(labelsize=fs * 0.85)
        pad.set_title("pad, top view", fontsize=fs)
        (self.pad_track,) = pad.plot([], [], color="tab:blue", lw=1.0)
        (self.pad_dot,) = pad.plot([], [], "o", color="k", ms=3.5 * scale)

    # -- geometry ---------------------------------------------------------------------------------
    def _to_plot(self, p: np.ndarray) -> np.ndarray:
        """Launch (x, y, z) -> plot (x, z, y)."""
        return p[..., [0, 2, 1]]

    def _glyph(self, anchor_plot: np.ndarray, offsets_launch: np.ndarray) -> np.ndarray:
        return anchor_plot + self._to_plot(offsets_launch) * self.glyph * self.enlarge

    def rocket_polygons(self, i: int):
        s = self.flight.state[i]
        axes = _body_axes(s[EULER])
        x_b, y_b, z_b = axes[:, 0], axes[:, 1], axes[:, 2]
        anchor = self._to_plot(s[POS])
        n, r, length = self.SEGMENTS, self.vehicle.radius, self.vehicle.length
        tail = _ring(np.zeros(3), x_b, y_b, z_b, r, n)
        nose = tail - x_b * length
        quads, shades = [], []
        light = np.array([0.4, -0.5, 0.75])
        light /= np.linalg.norm(light)
        for k in range(n):
            j = (k + 1) % n
            quad = np.array([tail[k], tail[j], nose[j], nose[k]])
            quads.append(self._glyph(anchor, quad))
            normal = 0.5 * (tail[k] + tail[j])
            normal /= np.linalg.norm(normal)
            shades.append(0.35 + 0.55 * max(0.0, float(normal @ light[[0, 2, 1]])))
        cap = self._glyph(anchor, nose)
        quads.append(cap)
        shades.append(0.3)
        colors = [(c, c, c, 1.0) for c in shades]
        # plume: a cone from the nozzle, opposite the thrust, length with |T|
        a = self._action(i)
        thrust, dy, dz = self.vehicle.action_to_control(a)
        direction = -(axes @ self.vehicle.thrust_vector_body(np.array([1.0, dy, dz])))
        direction /= np.linalg.norm(direction)
        plume_len = 1.1 * length * thrust / self.vehicle.thrust_max
        if direction[1] < 0:  # cut at the ground (the glyph is enlarged, the pad is not)
            plume_len = min(plume_len, s[1] / (-direction[1] * self.glyph[2] * self.enlarge))
        base = _ring(np.zeros(3), direction, y_b, z_b, 0.8 * r, n)
        tip = direction * plume_len
        cones = [self._glyph(anchor, np.array([base[k], base[(k + 1) % n], tip])) for k in range(n)]
        return quads, colors, cones

    def _action(self, i: int) -> np.ndarray:
        a = self.flight.action
        row = a[i] if i < len(a) and np.all(np.isfinite(a[i])) else a[max(0, i - 1)]
        return np.clip(np.nan_to_num(row), -1.0, 1.0)

    # -- text -------------------------------------------------------------------------------------
    def telemetry_text(self, i: int) -> str:
        s, t = self.flight.state[i], float(self.flight.time[i])
        v = s[VEL]
        a = self._action(i)
        thrust, dy, dz = self.vehicle.action_to_control(a)
        prop = s[MASS] - self.vehicle.dry_mass
        prop0 = self.flight.state[0, MASS] - self.vehicle.dry_mass
        phi, psi, gamma = s[EULER]
        lines = [
            f"t           {t:6.1f} s  (x{self.playback:.2g} real time)",
            f"altitude    {s[1]:6.0f} m" if s[1] >= 100 else f"altitude    {max(s[1], 0.0):6.1f} m",
            f"speed       {np.linalg.norm(v):6.1f} m/s",
            f"  vertical  {v[1]:6.1f} m/s",
            f"  across    {np.hypot(v[0], v[2]):6.1f} m/s",
            f"throttle    {100 * thrust / self.vehicle.thrust_max:6.0f} %  ({thrust / 1e3:.0f} kN)",
            f"gimbal      {np.degrees(dy):+5.1f}, {np.degrees(dz):+5.1f} deg",
            f"propellant  {prop:6.0f} kg ({100 * prop / max(prop0, 1e-9):.0f} %)",
            f"pitch {phi:+6.1f}  yaw {psi:+5.1f}  roll {gamma:+5.1f}",
        ]
        return "\n".join(lines)

    def verdict_text(self) -> tuple[str, str]:
        r = self.flight.record
        reason = r.get("end_reason", "")
        vel = r.get("touchdown_velocity") or [np.nan] * 3
        err = r.get("landing_error", np.nan)
        if r.get("success"):
            return (f"$\\bf{{C1\\ met}}$: landed\n{err:.1f} m from the centre, {abs(vel[1]):.2f} m/s down,\n"
                    f"{np.hypot(vel[0], vel[2]):.2f} m/s across", "tab:green")
        detail = reason.replace("_", " ") if reason else "did not land"
        if str(reason).startswith("landed"):
            detail += (f"\n{err:.1f} m from the centre, {abs(vel[1]):.2f} m/s down,\n"
                       f"{np.hypot(vel[0], vel[2]):.2f} m/s across")
        return f"$\\bf{{C1\\ missed}}$: {detail}", "tab:red"

    # -- one frame --------------------------------------------------------------------------------
    def draw(self, i: int, final: bool = False) -> np.ndarray:
        s = self.flight.state
        p = s[: i + 1, POS]
        self.track.set_data_3d(p[:, 0], p[:, 2], p[:, 1])
        self.shadow.set_data_3d(p[:, 0], p[:, 2], np.zeros(len(p)))
        quads, colors, cones = self.rocket_polygons(i)
        self.body.set_verts(quads)
        self.body.set_facecolor(colors)
        self.plume.set_verts(cones)
        self.telemetry.set_text(self.telemetry_text(i))
        near = np.max(np.abs(p[:, [0, 2]]), axis=1) <= 3 * max(25.0, 2.5 * self.success.zone_half_width)
        self.pad_track.set_data(p[near, 0], p[near, 2])
        self.pad_dot.set_data([p[-1, 0]], [p[-1, 2]])
        if final:
            text, color = self.verdict_text()
            self.verdict.set_text(text)
            self.verdict.set_color(color)
            self.verdict.get_bbox_patch().set_edgecolor(color)
        self.verdict.set_visible(final)
        self.canvas.draw()
        image = np.asarray(self.canvas.buffer_rgba())[:, :, :3]
        return image.copy()

    def close(self) -> None:
        self.fig.clear()


def frames(flight: Flight, stride: int = 1, size: tuple[int, int] = DEFAULT_SIZE,
           fps: int = 10) -> Iterator[np.ndarray]:
    """The animation's distinct frames, (H, W, 3) uint8; the last carries the verdict."""
    renderer = Renderer(flight, size, fps, stride)
    idx = frame_indices(len(flight.time), stride)
    try:
        for k, i in enumerate(idx):
            yield renderer.draw(i, final=k == len(idx) - 1)
    finally:
        renderer.close()


# ---------------------------------------------------------------------------------------------
# files

def check_options(out: str | Path, *, fps: int, stride: int, size: tuple[int, int], hold: float,
                  force: bool) -> Path:
    """Validate the options and the output location before any work."""
    out = Path(out)
    if out.suffix.lower() not in FORMATS:
        raise ValueError(f"--out must end in .mp4 or .gif, got {out}")
    for name, value, (lo, hi) in (("--fps", fps, FPS_RANGE), ("--stride", stride, STRIDE_RANGE)):
        if not isinstance(value, int) or not lo <= value <= hi:
            raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {value!r}")
    w, h = size
    for name, value in (("width", w), ("height", h)):
        if not isinstance(value, int) or not SIZE_RANGE[0] <= value <= SIZE_RANGE[1] or value % 2:
            raise ValueError(f"--size {name} must be an even integer in [{SIZE_RANGE[0]}, {SIZE_RANGE[1]}] "
                             f"pixels, got {value!r}")
    if not HOLD_RANGE[0] <= hold <= HOLD_RANGE[1]:
        raise ValueError(f"--hold must be in [{HOLD_RANGE[0]}, {HOLD_RANGE[1]}] s, got {hold!r}")
    if out.is_dir():
        raise ValueError(f"--out {out} is a directory")
    if out.exists() and not force:
        raise ValueError(f"--out {out} exists; pass --force to overwrite it")
    parent = out.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK):
        raise ValueError(f"--out: cannot write under {parent}")
    return out


def parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"--size must be WIDTHxHEIGHT in pixels (e.g. 800x450), got {text!r}") from None
    return w, h


def hold_frames(hold: float, fps: int) -> int:
    return int(round(hold * fps))


def expected_frame_count(n_states: int, stride: int, fps: int, hold: float, suffix: str) -> int:
    """Frames in the file: the drawn states, plus, in an MP4, the last one repeated for
    ``hold`` s (a GIF shows its last frame for ``hold`` s longer instead)."""
    n = len(frame_indices(n_states, stride))
    return n + (hold_frames(hold, fps) if suffix.lower() == ".mp4" else 0)


@contextlib.contextmanager
def _atomic_path(path: Path):
    """A temporary path beside ``path`` (same suffix, for the encoder) moved onto it when the
    block succeeds."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=path.suffix)
    os.close(fd)
    try:
        yield tmp
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


GIF_KEY_COLORS = ((255, 140, 26), (31, 119, 180), (44, 160, 44), (214, 39, 40), (0, 0, 0))  # plume, plot colours


def _gif_palette():
    """One fixed palette for every frame: each key colour blended towards white in 12 steps,
    and 36 greys (the rocket, panes, text). Small files, no flicker, and the plume and the
    plot colours survive (a palette fitted to the frames spends itself on greys)."""
    from PIL import Image

    colors = [tuple(round(c * (1 - w) + 255 * w) for c in key)
              for key in GIF_KEY_COLORS for w in np.linspace(0.0, 0.92, 12)]
    colors += [(g, g, g) for g in np.linspace(0, 255, 36).round().astype(int)]
    flat = [int(v) for rgb in colors for v in rgb]
    palette = Image.new("P", (1, 1))
    palette.putpalette(flat + flat[:3] * (256 - len(colors)))
    return palette


def write_animation(flight: Flight, out: str | Path, *, fps: int = 10, stride: int = 1,
                    size: tuple[int, int] = DEFAULT_SIZE, hold: float = 1.5, force: bool = False,
                    progress: bool = False) -> dict[str, Any]:
    """Draw ``flight`` to ``out`` (.mp4 or .gif); returns ``{"path", "frames", "size",
    "playback", "bytes"}``."""
    import imageio.v2 as imageio

    out = check_options(out, fps=fps, stride=stride, size=size, hold=hold, force=force)
    suffix = out.suffix.lower()
    n_hold = hold_frames(hold, fps)
    idx = frame_indices(len(flight.time), stride)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(idx), desc="frames", leave=False)
    count = 0
    with _atomic_path(out) as tmp:
        if suffix == ".mp4":
            writer = imageio.get_writer(tmp, format="FFMPEG", mode="I", fps=fps, codec="libx264",
                                        pixelformat="yuv420p", macro_block_size=2, quality=None,
                                        ffmpeg_log_level="error", ffmpeg_params=["-crf", "20", "-threads", "1"])
            try:
                last = None
                for frame in frames(flight, stride, size, fps):
                    writer.append_data(frame)
                    last, count = frame, count + 1
                    if bar is not None:
                        bar.update()
                for _ in range(n_hold):
                    writer.append_data(last)
                    count += 1
            finally:
                writer.close()
        else:
            from PIL import Image

            drawn = []
            for frame in frames(flight, stride, size, fps):
                drawn.append(frame)
                if bar is not None:
                    bar.update()
            palette = _gif_palette()
            quantized = [np.asarray(Image.fromarray(f).quantize(palette=palette, dither=Image.Dither.NONE)
                                    .convert("RGB")) for f in drawn]
            step_ms = 1000.0 / fps
            durations = [step_ms] * len(quantized)
            durations[-1] = step_ms + 1000.0 * hold
            imageio.mimwrite(tmp, quantized, format="GIF", duration=durations, loop=0)
            count = len(quantized)
    if bar is not None:
        bar.close()
    return {"path": out, "frames": count, "size": size, "playback": stride * flight.config.dt * fps,
            "bytes": out.stat().st_size, "duration_s": float(flight.time[-1])}
