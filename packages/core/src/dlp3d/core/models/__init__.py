"""Models: 3D-DLP variants, 2D-DLP and the shared building blocks."""
