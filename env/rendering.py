"""A map of the deployment: UEs coloured by serving AeBS, AeBSs with their observation circles and recent tracks."""

from __future__ import annotations

from collections import deque
from typing import TYPE_CHECKING

import numpy as np

from env.config import AeBSConfig

if TYPE_CHECKING:
    from env.simulator import AeBSSimulator

_TRACK_LENGTH = 20


class DeploymentRenderer:
    """Draws an :class:`~env.simulator.AeBSSimulator` with matplotlib (imported lazily: rendering is optional)."""

    def __init__(self, config: AeBSConfig, render_mode: str, size_px: int = 600) -> None:
        # rgb_array draws on a bare Agg canvas, so it works without a display whatever the pyplot backend.
        import matplotlib.pyplot as plt
        from matplotlib.backends.backend_agg import FigureCanvasAgg

        self.config = config
        self.render_mode = render_mode
        self._plt = plt
        dpi = 100
        if render_mode == "human":
            plt.ion()
            self.fig = plt.figure(figsize=(size_px / dpi, size_px / dpi), dpi=dpi)
        else:
            from matplotlib.figure import Figure

            self.fig = Figure(figsize=(size_px / dpi, size_px / dpi), dpi=dpi)
            FigureCanvasAgg(self.fig)
        self.ax = self.fig.add_subplot(1, 1, 1)
        self._tracks: deque[np.ndarray] = deque(maxlen=_TRACK_LENGTH)
        self._cmap = plt.get_cmap("tab20")

    def reset(self) -> None:
        self._tracks.clear()

    def render(self, sim: AeBSSimulator) -> np.ndarray | None:
        cfg = self.config
        if not self._tracks or not np.array_equal(self._tracks[-1], sim.aebs_xy):
            self._tracks.append(sim.aebs_xy.copy())
        ax = self.ax
        ax.clear()
        m = sim.metrics
        colours = self._cmap(np.arange(cfg.n_aebs) % 20)
        if m is not None:
            ax.scatter(sim.ue_xy[:, 0], sim.ue_xy[:, 1], s=10, c=colours[m.association], marker=".", alpha=0.8)
        tracks = np.stack(self._tracks)  # (T, M, 2)
        for i in range(cfg.n_aebs):  # drawing only: one artist per AeBS is what matplotlib needs
            ax.plot(tracks[:, i, 0], tracks[:, i, 1], "-", color=colours[i], lw=1, alpha=0.6)
            ax.add_patch(
                self._plt.Circle(sim.aebs_xy[i], cfg.obs_range_m, color=colours[i], fill=False, lw=0.8, ls="--")
            )
        ax.scatter(sim.aebs_xy[:, 0], sim.aebs_xy[:, 1], s=60, c=colours, marker="^", edgecolors="k", zorder=3)
        ax.set_xlim(0, cfg.area_m)
        ax.set_ylim(0, cfg.area_m)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        if m is not None:
            ee = float(m.energy_efficiency) * 1e-6
            ax.set_title(
                f"{cfg.scenario}, step {sim.t}: EE {ee:.2f} Mbit/J, C {float(m.capacity_bps) * 1e-6:,.0f} Mbit/s, "
                f"P {float(m.total_power_w):,.0f} W",
                fontsize=9,
            )
        if self.render_mode == "human":
            self.fig.canvas.draw_idle()
            self._plt.pause(0.001)
            return None
        self.fig.canvas.draw()
        return np.asarray(self.fig.canvas.buffer_rgba())[..., :3].copy()

    def close(self) -> None:
        if self.render_mode == "human":
            self._plt.close(self.fig)
