"""Calibration of the -cl / -gd / -gdc front-ends (``uno-gym calibrate loop | consistency | link``)."""
