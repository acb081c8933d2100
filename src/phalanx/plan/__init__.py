"""The mission planner: predict a plan's error, suggest a better plan (``phalanx plan``)."""

from phalanx.plan.prediction import Percentiles, Prediction, predict
from phalanx.plan.suggest import Suggestion, suggest

__all__ = ["Percentiles", "Prediction", "Suggestion", "predict", "suggest"]
