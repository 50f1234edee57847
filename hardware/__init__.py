"""Cameras, detectors, calibration and arm drivers. Filled by the hardware issue."""
