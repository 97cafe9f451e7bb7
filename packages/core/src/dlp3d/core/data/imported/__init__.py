"""Datasets imported from the user's own files: folders of PLY point clouds (:mod:`.ply_folder`) and RGB-D
frames with intrinsics and poses (:mod:`.rgbd_frames`).

An imported dataset is written in the project's on-disk format (docs/DATA_FORMAT.md) under
``<data root>/<name>/`` with an ``imported`` block in its manifest; :mod:`.register` finds such manifests
under the data root and registers each one by its name, so ``train``, ``recon``, ``view`` and ``edit`` use it
like a built-in dataset without code changes.
"""
