"""flatslip-capture-point: a capture-point foothold planner plugin for flatslip."""

from flatslip_capture_point.planner import CapturePointPlanner

__all__ = ["CapturePointPlanner"]
__version__ = "0.1.0"
