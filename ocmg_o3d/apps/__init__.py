"""Applications of oriented normals: Poisson reconstruction, normal-guided denoising and the rendered gallery.

Each validates its input before calling Open3D or pymeshlab, whose crashes cannot be caught.
"""
