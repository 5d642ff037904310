"""Camera calibration, frame sources (folder, video, device, network stream) and sinks.

``open_camera("folder:DIR")`` picks a source by scheme (see :mod:`.registry`); sources are
imported only when asked for.
"""

from .frame import CameraSource, Frame
from .registry import SOURCES, open_camera, parse_camera_spec

__all__ = ["CameraSource", "Frame", "SOURCES", "open_camera", "parse_camera_spec"]
