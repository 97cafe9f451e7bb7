"""dlp3d.eval"""
