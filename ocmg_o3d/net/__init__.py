"""OCMG-Net, the refiner's network: its modules (named after the paper), patches, losses, training and weights I/O.

Imported by :mod:`ocmg_o3d.refine` at call time only; importing this package imports nothing heavy.
"""
