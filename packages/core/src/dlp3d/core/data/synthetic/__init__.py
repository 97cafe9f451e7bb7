"""Seeded synthetic dataset generators: ``generic-shapes`` (coloured point clouds -> voxels),
``generic-shapes-rgbd`` and ``2d-generic-shapes`` (MuJoCo-rendered RGB-D with instance masks).

Importing :mod:`dlp3d.core.data.synthetic.register` registers them in the dataset registry.
"""
