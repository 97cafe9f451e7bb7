"""dlp3d.core"""
