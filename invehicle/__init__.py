"""Deep Steering model in a CAN-bus driven in-vehicle pipeline."""
__version__ = "0.1.0"
__all__ = ["__version__"]
