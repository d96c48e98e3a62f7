"""depthkit: depth-camera data to training data for learned collision avoidance."""

__version__ = "0.1.0"

__all__ = ["__version__"]
