"""Rerun recordings (:mod:`.rerun`) and PNG figures (:mod:`.figures`) of decompositions and latent edits."""
