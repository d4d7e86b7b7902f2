"""``render_mode="rgb_array"``: a 3-D view of the rocket, its attitude, thrust and track."""

from __future__ import annotations

import numpy as np

from rocketland.physics.frames import quat_to_matrix


def render_rgb(state: np.ndarray, track: np.ndarray, control: np.ndarray, config,
               size: tuple[int, int] = (480, 480)) -> np.ndarray:
    """Draw with Matplotlib's Agg canvas and return an (H, W, 3) uint8 image.

    Axes: launch-frame x (horizontal), z (horizontal) and y (up), in metres. The rocket is drawn
    as its body axis (nose to tail), the thrust as a line from the nozzle (its length
    proportional to |T|), the pad as the +-10 m zone. When the view spans more than a few
    hundred metres the rocket and thrust are enlarged so they stay visible (the title says by
    how much).
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(size[0] / 100, size[1] / 100), dpi=100)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_subplot(projection="3d")
    r = state[0:3]
    rot = quat_to_matrix(state[6:10])
    span = max(60.0, 1.2 * float(np.max(np.abs(track[:, [0, 2]]))) if len(track) else 60.0)
    height = max(100.0, 1.1 * float(np.max(track[:, 1])) if len(track) else 100.0)
    enlarge = max(1.0, 0.08 * max(span, height) / config.vehicle.length)
    half = 0.5 * config.vehicle.length * enlarge
    tail = r + rot[:, 0] * half
    nose = r - rot[:, 0] * half
    tb = config.vehicle.thrust_vector_body(control)
    thrust_dir = rot @ tb / config.vehicle.thrust_max * 1.25 * config.vehicle.length * enlarge
    # plot in (x, z, y) so that "up" is the plot's vertical axis
    if len(track) > 1:
        ax.plot(track[:, 0], track[:, 2], track[:, 1], color="0.5", lw=1)
    ax.plot([nose[0], tail[0]], [nose[2], tail[2]], [nose[1], tail[1]], color="k", lw=3)
    ax.plot([tail[0], tail[0] - thrust_dir[0]], [tail[2], tail[2] - thrust_dir[2]],
            [tail[1], tail[1] - thrust_dir[1]], color="tab:orange", lw=2)
    zone = config.success.zone_half_width
    ax.plot([-zone, zone, zone, -zone, -zone], [-zone, -zone, zone, zone, -zone], [0] * 5, color="tab:green")
    ax.set_xlim(-span, span)
    ax.set_ylim(-span, span)
    ax.set_zlim(0, height)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("z [m]")
    ax.set_zlabel("y [m]")
    scale = f" (rocket drawn x{enlarge:.0f})" if enlarge > 1.5 else ""
    ax.set_title(f"y = {r[1]:.0f} m, |v| = {np.linalg.norm(state[3:6]):.1f} m/s{scale}")
    canvas.draw()
    image = np.asarray(canvas.buffer_rgba())[:, :, :3].copy()
    return image
