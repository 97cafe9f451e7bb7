"""dlp3d.baselines"""
