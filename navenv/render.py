"""Plotting helpers for :class:`navenv.simulator.Trajectory` (optional, needs matplotlib).

matplotlib is imported lazily inside the functions, so ``import navenv.render`` works without
it; calling a function without it raises an ImportError that says how to install it
(``pip install "navenv[plot]"``). Without a display (a headless Linux machine, CI), the
non-interactive Agg backend is selected before pyplot is first imported.

Functions
---------
plot_trajectories
    Every agent's outputs in one or more layers (ideal model, navigator, real plant), with the
    broadcast instants as small ticks along the bottom of the axes.
plot_error
    The error :math:`\\max_i \\|y_i^a(t) - y_i^b(t)\\|_\\infty` between two layers.
trajectory_image
    :func:`plot_trajectories` rendered off-screen into an RGB array (for environment rendering).
"""

from __future__ import annotations

import os
import sys

import numpy as np

__all__ = ["LAYER_STYLES", "layer_symbol", "plot_error", "plot_trajectories", "trajectory_image"]

#: Line style of each layer in :func:`plot_trajectories`.
LAYER_STYLES = {"navigator": "-", "ideal": ":", "real": "--"}

_LAYER_SYMBOLS = {"navigator": "y^s", "ideal": "y^{id}", "real": "y"}
_LAYER_NAMES = {"navigator": "navigator", "ideal": "ideal model", "real": "real plant"}
_INSTALL_HINT = 'matplotlib is needed for plotting; install it with: pip install "navenv[plot]"'


def _matplotlib():
    """Import matplotlib (Agg backend when there is no display) or raise a helpful ImportError."""
    try:
        import matplotlib
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError(_INSTALL_HINT) from exc
    headless = sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    )
    if headless and "MPLBACKEND" not in os.environ and "matplotlib.pyplot" not in sys.modules:
        matplotlib.use("Agg")
    return matplotlib


def _pyplot():
    _matplotlib()
    import matplotlib.pyplot as plt

    return plt


def _new_axes(ax):
    if ax is not None:
        return ax
    plt = _pyplot()
    _, ax = plt.subplots(figsize=(8, 4.5))
    return ax


def _check_layer(name: str) -> str:
    if name not in LAYER_STYLES:
        raise ValueError(f"layer: unknown {name!r}; valid are {sorted(LAYER_STYLES)}")
    return name


def layer_symbol(name: str) -> str:
    """The output symbol of a layer in matplotlib mathtext (``"navigator"`` -> ``"y^s"``).

    Parameters
    ----------
    name : {"navigator", "ideal", "real"}

    Returns
    -------
    str
        The symbol without dollar signs.
    """
    return _LAYER_SYMBOLS[_check_layer(name)]


def plot_trajectories(
    traj,
    ax=None,
    layers=("navigator", "ideal", "real"),
    show_broadcasts: bool = True,
    *,
    styles: dict | None = None,
    label_suffix: str = "",
    agent_labels: bool = True,
    linewidth: float = 1.4,
):
    """Plot every agent's outputs against time, one colour per agent and one line style per layer.

    Parameters
    ----------
    traj : Trajectory
        The result of :func:`navenv.simulate`.
    ax : matplotlib.axes.Axes, optional
        Axes to draw on; a new figure is created when omitted.
    layers : sequence of {"navigator", "ideal", "real"}
        Layers to draw. Line styles are :data:`LAYER_STYLES` (navigator solid, ideal dotted, real
        dashed) unless ``styles`` overrides them.
    show_broadcasts : bool
        Draw each broadcast ``(t, i)`` as a short vertical tick in agent ``i``'s colour, agent
        ``i`` on its own row along the bottom of the axes.
    styles : dict, optional
        Line style per layer, overriding :data:`LAYER_STYLES` (used to overlay two runs).
    label_suffix : str
        Appended to every legend label (for example ``" (I)"`` when overlaying runs).
    agent_labels : bool
        Label the lines of the first layer with the agent (and its broadcast count); when False,
        only the layer entries are labelled.
    linewidth : float
        Line width of the curves.

    Returns
    -------
    matplotlib.axes.Axes
        The axes drawn on.

    Raises
    ------
    ImportError
        matplotlib is not installed.
    ValueError
        An unknown layer name.
    """
    matplotlib = _matplotlib()
    from matplotlib.lines import Line2D

    ax = _new_axes(ax)
    layers = [_check_layer(name) for name in layers]
    style = dict(LAYER_STYLES)
    style.update(styles or {})
    t = np.asarray(traj.t)
    N = int(traj.navigator.y.shape[1])
    m = int(traj.navigator.y.shape[2])
    colours = matplotlib.colormaps["tab10"].colors
    agents = np.asarray([b[1] for b in traj.broadcasts], dtype=np.int64)
    times = np.asarray([b[0] for b in traj.broadcasts], dtype=np.float64)

    for li, layer in enumerate(layers):
        y = np.asarray(getattr(traj, layer).y)
        for i in range(N):
            for k in range(m):
                label = None
                if agent_labels and li == 0 and k == 0:
                    label = f"agent {i + 1}"
                    if show_broadcasts:
                        label += f" ({int(np.sum(agents == i))} broadcasts)"
                    label += label_suffix
                ax.plot(t, y[:, i, k], color=colours[i % len(colours)], linestyle=style[layer],
                        linewidth=linewidth, label=label)  # fmt: skip
    # One legend entry per layer, in black, for the line styles.
    handles, labels = ax.get_legend_handles_labels()
    if len(layers) > 1 or not agent_labels:
        for layer in layers:
            handles.append(Line2D([], [], color="black", linestyle=style[layer],
                                  linewidth=linewidth))  # fmt: skip
            labels.append(f"{_LAYER_NAMES[layer]} ${_LAYER_SYMBOLS[layer]}${label_suffix}")

    if show_broadcasts and times.size:
        _broadcast_ticks(ax, times, agents, N, colours)

    if t.size:
        if t.size > 1:
            ax.set_xlim(t[0], t[-1])
    ax.set_xlabel("time t [s]")
    names = ", ".join(f"${_LAYER_SYMBOLS[layer]}_i$" for layer in layers)
    ax.set_ylabel(f"outputs {names}")
    ax.grid(True, alpha=0.3)
    ax.legend(handles, labels, fontsize="small", loc="upper right")
    return ax


def _broadcast_ticks(ax, times, agents, N, colours) -> None:
    """Ticks along the bottom, one row per agent, below the curves (the y range is extended)."""
    from matplotlib.collections import LineCollection

    row = min(0.03, 0.24 / max(N, 1))
    band = 0.01 + N * row + 0.01  # axes fraction taken by the ticks
    lim = ax.dataLim
    if np.isfinite(lim.y0) and np.isfinite(lim.y1):
        span = max(lim.y1 - lim.y0, 1e-12)
        top = lim.y1 + 0.05 * span
        # Choose the bottom so that the curves start above the tick band.
        bottom = lim.y0 - band * (top - lim.y0) / (1.0 - band)
        ax.set_ylim(bottom, top)
    trans = ax.get_xaxis_transform()  # x in data, y in axes fraction
    for i in range(N):
        ti = times[agents == i]
        if ti.size:
            lo = 0.01 + i * row
            segments = [((tk, lo), (tk, lo + 0.8 * row)) for tk in ti]
            ticks = LineCollection(segments, transform=trans, colors=[colours[i % len(colours)]],
                                   linewidths=0.9)  # fmt: skip
            ax.add_collection(ticks, autolim=False)


def plot_error(traj, ax=None, which=("real", "navigator"), label=None, **line_kw):
    """Plot the error :math:`\\max_i \\|y_i^a(t) - y_i^b(t)\\|_\\infty` between two layers.

    Parameters
    ----------
    traj : Trajectory
        The result of :func:`navenv.simulate`.
    ax : matplotlib.axes.Axes, optional
        Axes to draw on; a new figure is created when omitted.
    which : (str, str)
        The layers ``(a, b)``, each of ``"navigator"``, ``"ideal"``, ``"real"``; the default is
        the real-navigator error :math:`\\|y - y^s\\|_\\infty` (the price of uncertainty).
    label : str, optional
        Legend label; defaults to the formula of the error.
    **line_kw
        Passed on to ``Axes.plot`` (colour, line style, ...).

    Returns
    -------
    matplotlib.axes.Axes
        The axes drawn on.

    Raises
    ------
    ImportError
        matplotlib is not installed.
    ValueError
        ``which`` is not two known layer names.
    """
    _matplotlib()
    if len(which) != 2:
        raise ValueError(f"which: expected two layer names, got {which!r}")
    a, b = (_check_layer(name) for name in which)
    ax = _new_axes(ax)
    formula = f"$\\|{_LAYER_SYMBOLS[a]}(t) - {_LAYER_SYMBOLS[b]}(t)\\|_\\infty$"
    ax.plot(traj.t, traj.error(a, b), label=label if label is not None else formula, **line_kw)
    t = np.asarray(traj.t)
    if t.size:
        if t.size > 1:
            ax.set_xlim(t[0], t[-1])
    ax.set_xlabel("time t [s]")
    ax.set_ylabel(formula)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small")
    return ax


def trajectory_image(traj, *, figsize=(6.4, 3.6), dpi: int = 100, **kwargs) -> np.ndarray:
    """Render :func:`plot_trajectories` off-screen and return the picture as an RGB array.

    The figure is drawn on its own Agg canvas (no pyplot, no window, nothing left open), so it
    works headless and whatever backend is active.

    Parameters
    ----------
    traj : Trajectory
        The result of :func:`navenv.simulate`.
    figsize : (float, float)
        Figure size in inches.
    dpi : int
        Resolution; the image is ``round(figsize[1] * dpi)`` by ``round(figsize[0] * dpi)``.
    **kwargs
        Passed on to :func:`plot_trajectories` (``layers``, ``show_broadcasts``, ...).

    Returns
    -------
    ndarray of uint8, shape (H, W, 3)
        The RGB image.

    Raises
    ------
    ImportError
        matplotlib is not installed.
    """
    _matplotlib()
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, dpi=dpi, layout="tight")
    canvas = FigureCanvasAgg(fig)
    plot_trajectories(traj, ax=fig.add_subplot(), **kwargs)
    canvas.draw()
    rgba = np.asarray(canvas.buffer_rgba())
    return np.ascontiguousarray(rgba[..., :3], dtype=np.uint8)
