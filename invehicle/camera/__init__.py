"""Camera calibration, frame sources (folder, video, device, network stream) and sinks."""
