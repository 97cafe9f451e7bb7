"""Datasets: on-disk format, readers, generators and the registry."""
