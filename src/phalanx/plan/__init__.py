"""The mission planner: predict a plan's error, suggest a better plan (``phalanx plan``)."""

from phalanx.plan.prediction import Percentiles, Prediction, predict

__all__ = ["Percentiles", "Prediction", "predict"]
