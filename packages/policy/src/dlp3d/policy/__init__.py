"""dlp3d.policy"""
