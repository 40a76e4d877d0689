"""Drawing a structure to an RGB array (matplotlib's Agg canvas, no window needed).

Planar structures are drawn as they are; 3-D ones in a fixed oblique orthographic
view. Bars are thick dark lines, cables thin red, springs blue; nodes are dots. With a
ground (the locomotion envs) the view follows the centre of mass, the ground is a grid
of 0.5 m squares, the nodes touching it are green and the goal direction is an arrow
from the centre of mass's foot.
"""

from __future__ import annotations

import numpy as np

from ..physics.model import TensegrityModel

_COLOURS = {"bar": "#222222", "cable": "#c0392b", "spring": "#2e6fb7"}
_WIDTHS = {"bar": 4.0, "cable": 1.5, "spring": 1.5}


class StructureRenderer:
    """Renders node positions (n, dim) of one model to (size, size, 3) uint8 frames."""

    def __init__(
        self,
        model: TensegrityModel,
        reference: np.ndarray,
        size: int = 400,
        follow: bool = False,
    ) -> None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        self.model = model
        self.kinds = [m.kind for m in model.structure.members]
        self.figure = Figure(figsize=(size / 100, size / 100), dpi=100)
        self.canvas = FigureCanvasAgg(self.figure)
        self.axes = self.figure.add_axes((0, 0, 1, 1))
        points = self.project(reference)
        centre = points.mean(axis=0)
        half = 1.6 * np.abs(points - centre).max() + 1e-9
        self.limits = (centre[0] - half, centre[0] + half, centre[1] - half, centre[1] + half)
        self.half = half
        self.follow = bool(follow)
        self._window = None

    def project(self, r: np.ndarray) -> np.ndarray:
        """(n, 2) screen coordinates of node positions."""
        if r.shape[1] == 2:
            return r
        azimuth, elevation = np.deg2rad(35.0), np.deg2rad(25.0)
        right = np.array([np.cos(azimuth), np.sin(azimuth), 0.0])
        up = np.array(
            [
                -np.sin(elevation) * np.sin(azimuth),
                np.sin(elevation) * np.cos(azimuth),
                np.cos(elevation),
            ]
        )
        return np.stack([r @ right, r @ up], axis=1)

    def draw(
        self, r: np.ndarray, goal: np.ndarray | None = None, contact: np.ndarray | None = None
    ) -> np.ndarray:
        """An RGB frame (size, size, 3) of the structure at node positions r (n, dim) m;
        with a ground, ``goal`` (dim,) the goal direction and ``contact`` (n,) bool the
        nodes touching the ground."""
        ax = self.axes
        ax.clear()
        r = np.asarray(r, dtype=float)
        limits = self.limits
        ground = self.model.ground
        if self.follow:
            centre = self.project(self.model.com(r)[None])[0]
            limits = (centre[0] - self.half, centre[0] + self.half,
                      centre[1] - self.half, centre[1] + self.half)  # fmt: skip
        ax.set_xlim(limits[0], limits[1])
        ax.set_ylim(limits[2], limits[3])
        ax.set_aspect("equal")
        ax.axis("off")
        if ground is not None:
            self._draw_ground(r, ground.height, goal)
        points = self.project(r)
        for k, kind in enumerate(self.kinds):
            i, j = self.model.pi[k], self.model.pj[k]
            ax.plot(
                points[[i, j], 0],
                points[[i, j], 1],
                color=_COLOURS[kind],
                linewidth=_WIDTHS[kind],
            )
        ax.plot(points[:, 0], points[:, 1], "o", color="#111111", markersize=5)
        if contact is not None and np.any(contact):
            ax.plot(points[contact, 0], points[contact, 1], "o", color="#27ae60", markersize=8)
        self.canvas.draw()
        return np.asarray(self.canvas.buffer_rgba())[..., :3].copy()

    def _draw_ground(self, r: np.ndarray, height: float, goal: np.ndarray | None) -> None:
        """The ground grid around the centre of mass's foot, and the goal arrow."""
        ax, dim = self.axes, r.shape[1]
        foot = self.model.com(r).copy()
        foot[-1] = height
        span = 2.0 * self.half
        ticks = np.arange(np.floor((foot[0] - span) / 0.5), np.ceil((foot[0] + span) / 0.5) + 1)
        if dim == 2:
            ends = np.array([[foot[0] - span, height], [foot[0] + span, height]])
            line = self.project(ends)
            ax.plot(line[:, 0], line[:, 1], color="#7f8c8d", linewidth=2.0)
        else:
            other = np.arange(np.floor((foot[1] - span) / 0.5), np.ceil((foot[1] + span) / 0.5) + 1)
            for a, values, lo, hi in ((0, ticks, foot[1] - span, foot[1] + span),
                                      (1, other, foot[0] - span, foot[0] + span)):  # fmt: skip
                for value in values * 0.5:
                    ends = np.zeros((2, 3))
                    ends[:, a] = value
                    ends[:, 1 - a] = (lo, hi)
                    ends[:, 2] = height
                    line = self.project(ends)
                    ax.plot(line[:, 0], line[:, 1], color="#d5d8dc", linewidth=0.8)
        if goal is not None:
            tip = self.project(np.stack([foot, foot + 0.5 * self.half * np.asarray(goal)]))
            ax.annotate("", xy=tip[1], xytext=tip[0],
                        arrowprops={"arrowstyle": "->", "color": "#2980b9", "lw": 2.5})  # fmt: skip

    def show(self) -> None:
        """Show the last frame in a window when matplotlib has an interactive backend."""
        import matplotlib
        import matplotlib.pyplot as plt

        if matplotlib.get_backend().lower() in ("agg", "pdf", "svg", "ps", "cairo", "template"):
            return  # headless: nothing to show, drawing already happened
        frame = np.asarray(self.canvas.buffer_rgba())[..., :3]
        if self._window is None:
            fig = plt.figure("tenseg-gym")
            self._window = (fig, fig.add_subplot(111).imshow(frame))
            fig.axes[0].axis("off")
        self._window[1].set_data(frame)
        plt.pause(0.001)

    def close(self) -> None:
        if self._window is not None:
            import matplotlib.pyplot as plt

            plt.close(self._window[0])
            self._window = None
