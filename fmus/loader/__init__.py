"""Wheel-loader (980G-class Z-bar) front linkage on the planar multibody engine: see README.md."""
