"""A side view of the quarter bogie as an RGB array: the rail around the wheel, the
wheel, frame and coach, each suspension's spring and damper, and the actuators with
their force."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

WIDTH, HEIGHT = 400, 400
EXAGGERATION = 10.0  # displacements are drawn ten times larger
STEP_DRAWN = 0.25  # at most, drawing units: a larger step or bump is drawn less enlarged
TRACK_SPAN = 3.0  # m of track drawn either side of the wheel (0.1 s either side if no speed)
WHEEL_R, FRAME_H, COACH_H = 0.15, 0.12, 0.3  # drawing units
FRAME_Y, COACH_Y = 0.75, 1.35  # rest heights of the frame and coach centres
SPRING_X = 0.45  # springs this far left of the wheel, dampers right (clear of the kN labels)
ACTUATOR_COLOR = "tab:red"
COACH_COLOR = "tab:orange"


def warn_without_render_mode(how: str) -> None:
    """As classic_control does when ``render()`` has no mode: nothing is drawn, and
    ``how`` says how to ask for frames."""
    import gymnasium as gym

    gym.logger.warn(f"render() without a render mode draws nothing; make the env with {how}")


def _spring(
    x: float, y0: float, y1: float, coils: int = 6, width: float = 0.05
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    ys = np.linspace(y0, y1, 2 * coils + 3)
    xs = np.full_like(ys, x)
    xs[1:-1:2] += width
    xs[2:-1:2] -= width
    return xs, ys


def _damper(ax: Any, x: float, y0: float, y1: float) -> None:
    """A cylinder on ``y0`` and a rod from ``y1`` to its piston, halfway."""
    from matplotlib.patches import Rectangle

    mid = 0.5 * (y0 + y1)
    ax.add_patch(Rectangle((x - 0.04, y0), 0.08, mid - y0 + 0.04, fill=False, lw=1))
    ax.plot([x, x], [mid, y1], color="k", lw=1)
    ax.plot([x - 0.03, x + 0.03], [mid, mid], color="k", lw=2)


def _actuator(ax: Any, y0: float, y1: float, force: float, force_max: float) -> None:
    """A body between ``y0`` and ``y1`` and an arrow of the force on the upper body."""
    from matplotlib.patches import Rectangle

    ax.add_patch(Rectangle((-0.05, y0), 0.1, y1 - y0, color=ACTUATOR_COLOR, alpha=0.8))
    length = 0.2 * force / force_max
    if abs(length) > 1e-3:
        ax.annotate(
            "",
            xy=(0.12, y1 + length),
            xytext=(0.12, y1),
            arrowprops={"arrowstyle": "->", "color": ACTUATOR_COLOR, "lw": 2},
        )
    ax.text(0.17, 0.5 * (y0 + y1), f"{force / 1e3:+.1f} kN", fontsize=7, color=ACTUATOR_COLOR)


def draw_bogie(sim: Any, i: int) -> NDArray[np.uint8]:
    """Render env ``i`` of a :class:`~rail_env.envs.core.BogieBatch`; ``(HEIGHT, WIDTH, 3)``.

    Heights are relative to the rail under the wheel, so a track that wanders by metres
    stays in the picture, and they are drawn ``EXAGGERATION`` times larger than the
    millimetres they are; a step or bump so high that it would be drawn larger than
    ``STEP_DRAWN`` is enlarged less (the paper's 1 m step a quarter of its size), so
    the bogie stays in the picture. The label gives the factor.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle, Rectangle

    config = sim.config
    state, level, time = sim.state[i], float(sim.level[i]), float(sim.time[i])
    fig = Figure(figsize=(WIDTH / 100, HEIGHT / 100), dpi=100)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_xlim(-1, 1)
    ax.set_ylim(-0.25, 1.75)
    ax.axis("off")
    # The rail either side of the wheel, which runs to the right.
    speed = sim.scenarios[i].get("speed")
    span = TRACK_SPAN / speed if speed else 0.1  # s
    x = np.linspace(-1.0, 1.0, 201)
    rail = sim.tracks[i].level(np.maximum(time + x * span, 0.0))
    size = abs(float(sim.scenarios[i].get("amplitude") or sim.scenarios[i].get("height") or 0))
    scale = min(EXAGGERATION, STEP_DRAWN / size) if size else EXAGGERATION
    ax.plot(x, scale * (rail - level), color="0.3", lw=3)
    u1, u2, u3 = (scale * (v - level) for v in state[:3])
    wheel_y, frame_y, coach_y = WHEEL_R + u3, FRAME_Y + u2, COACH_Y + u1
    ax.add_patch(Circle((0, wheel_y), WHEEL_R, color="0.2"))
    ax.add_patch(Rectangle((-0.5, frame_y - FRAME_H / 2), 1.0, FRAME_H, color="tab:blue"))
    ax.add_patch(Rectangle((-0.8, coach_y - COACH_H / 2), 1.6, COACH_H, color=COACH_COLOR))
    primary = (wheel_y + WHEEL_R, frame_y - FRAME_H / 2)
    secondary = (frame_y + FRAME_H / 2, coach_y - COACH_H / 2)
    for y0, y1 in (primary, secondary):
        ax.plot(*_spring(-SPRING_X, y0, y1), color="k", lw=1)
        _damper(ax, SPRING_X, y0, y1)
    placed = {"secondary": [secondary], "primary": [primary], "both": [secondary, primary]}
    force_max = config.limits.force_max(config.placement)
    for (y0, y1), f, f_max in zip(placed[config.placement], sim.force[i], force_max, strict=True):
        _actuator(ax, y0, y1, float(f), f_max)
    ax.text(-0.95, 1.65, f"t = {time:5.2f} s   {config.placement}/{config.actuator}", fontsize=9)
    ax.text(
        -0.95,
        -0.2,
        f"heights x{scale:.3g}, from the rail under the wheel",
        fontsize=7,
        color="0.4",
    )
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()
