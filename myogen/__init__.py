"""myogen: from an EMG calibration recording to verified firmware."""

__version__ = "0.1.0"
