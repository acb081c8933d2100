"""The planner's local web page (``phalanx plan serve``): FastAPI over :mod:`phalanx.plan`."""
