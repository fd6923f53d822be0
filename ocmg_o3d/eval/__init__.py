"""The benchmark: the shared protocol (variants, sampling), analytic shapes, metrics, the PCPNet format and ``bench``.

Used to measure the product against Open3D; nothing on the product path depends on it.
"""
