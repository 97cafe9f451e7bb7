"""Real loaders for external datasets, written against their real on-disk formats.

* :mod:`.uw_rgbd_scenes` — UW RGB-D Scenes v2 (``pc/NN.ply`` + ``NN.label``) with the paper's tabletop
  rearrangement augmentation (``rgbd-scenes-v2``);
* :mod:`.shapenet_scenes` — tabletop scenes of ShapeNetCore v2 meshes (``shapenet-scenes``) or of the object
  meshes robosuite ships (``robosuite-objects``), with :mod:`.meshes` (OBJ/MTL and STL readers);
* :mod:`.rlbench_demos` — RLBench demonstration folders, readable without RLBench (``rlbench``).

Importing :mod:`.register` registers them (``dlp3d.core.data.zoo`` does it).
"""
