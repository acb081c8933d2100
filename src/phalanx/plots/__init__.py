"""Figures: functions ``plot_x(ax, ...)`` that draw on a given Axes; no computation, no ``plt.show()``."""
