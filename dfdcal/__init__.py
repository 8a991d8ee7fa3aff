"""dfdcal: lens PSF calibration and h3 tables for depth from defocus (Ens & Lawrence 1993)."""

__version__ = "0.1.0"
