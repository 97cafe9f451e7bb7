"""Seeded protocols: reconstruction (:mod:`.recon`), ablations (:mod:`.ablate`); jobs in :mod:`.runner`."""
