"""Subcommands of dlp3d-eval (one module each)."""
