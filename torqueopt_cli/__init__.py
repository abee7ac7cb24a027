"""torqueopt: benchmark joint-torque optimization methods for redundant manipulators."""

__version__ = "0.1.0"
