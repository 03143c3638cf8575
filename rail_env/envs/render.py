"""A side view of the quarter bogie as an RGB array (track, wheel, frame, coach, springs)."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

WIDTH, HEIGHT = 400, 400
EXAGGERATION = 10.0  # displacements are drawn ten times larger


def _spring(x: float, y0: float, y1: float, coils: int = 6, width: float = 0.06):
    ys = np.linspace(y0, y1, 2 * coils + 3)
    xs = np.full_like(ys, x)
    xs[1:-1:2] += width
    xs[2:-1:2] -= width
    return xs, ys


def draw_bogie(state: NDArray[np.float64], level: float, time: float, config: Any) -> NDArray:
    """Render one frame; returns ``(HEIGHT, WIDTH, 3)`` uint8."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle, Rectangle

    fig = Figure(figsize=(WIDTH / 100, HEIGHT / 100), dpi=100)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_xlim(-1, 1)
    ax.set_ylim(-0.2, 1.8)
    ax.axis("off")
    u1, u2, u3 = (EXAGGERATION * v for v in state[:3])
    t = EXAGGERATION * level
    ax.plot([-1, 1], [t, t], color="0.3", lw=3)
    wheel_y, frame_y, coach_y = 0.2 + u3, 0.7 + u2, 1.3 + u1
    ax.add_patch(Circle((0, wheel_y), 0.18, color="0.2"))
    ax.add_patch(Rectangle((-0.5, frame_y - 0.06), 1.0, 0.12, color="tab:blue"))
    ax.add_patch(Rectangle((-0.8, coach_y - 0.1), 1.6, 0.3, color="tab:orange"))
    for x in (-0.3, 0.3):
        ax.plot(*_spring(x, wheel_y, frame_y - 0.06), color="k", lw=1)
        ax.plot(*_spring(x, frame_y + 0.06, coach_y - 0.1), color="k", lw=1)
    ax.text(-0.95, 1.7, f"t = {time:5.2f} s   {config.placement}/{config.actuator}", fontsize=9)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()
