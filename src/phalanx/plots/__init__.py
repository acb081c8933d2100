"""Figures: ``plot_x(ax, ...)`` functions draw on a given Axes.

No computation, no ``plt.show()``.
"""
