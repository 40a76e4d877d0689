"""Drawing a structure to an RGB array (matplotlib's Agg canvas, no window needed).

Planar structures are drawn as they are; 3-D ones in a fixed oblique orthographic
view. Bars are thick dark lines, cables thin red, springs blue; nodes are dots.
"""

from __future__ import annotations

import numpy as np

from ..physics.model import TensegrityModel

_COLOURS = {"bar": "#222222", "cable": "#c0392b", "spring": "#2e6fb7"}
_WIDTHS = {"bar": 4.0, "cable": 1.5, "spring": 1.5}


class StructureRenderer:
    """Renders node positions (n, dim) of one model to (size, size, 3) uint8 frames."""

    def __init__(self, model: TensegrityModel, reference: np.ndarray, size: int = 400) -> None:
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

    def draw(self, r: np.ndarray) -> np.ndarray:
        """An RGB frame (size, size, 3) of the structure at node positions r."""
        ax = self.axes
        ax.clear()
        ax.set_xlim(self.limits[0], self.limits[1])
        ax.set_ylim(self.limits[2], self.limits[3])
        ax.set_aspect("equal")
        ax.axis("off")
        points = self.project(np.asarray(r, dtype=float))
        for k, kind in enumerate(self.kinds):
            i, j = self.model.pi[k], self.model.pj[k]
            ax.plot(
                points[[i, j], 0],
                points[[i, j], 1],
                color=_COLOURS[kind],
                linewidth=_WIDTHS[kind],
            )
        ax.plot(points[:, 0], points[:, 1], "o", color="#111111", markersize=5)
        self.canvas.draw()
        return np.asarray(self.canvas.buffer_rgba())[..., :3].copy()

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
