"""Operator station for hybrid visual inspection cells (Liu et al., Sensors 2017)."""

__version__ = "0.1.0"
