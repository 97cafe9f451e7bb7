"""Frames: live capture -> fuse -> voxelise (rollouts), and replay-based extraction of demos (datasets)."""

from .extract import FAR, NEAR, extract_frames, replay_demo
from .fuse import LiveFrame, frame_from_env, fuse_capture
from .store import FrameStore, Trajectory

__all__ = [
    "FAR",
    "NEAR",
    "FrameStore",
    "LiveFrame",
    "Trajectory",
    "extract_frames",
    "frame_from_env",
    "fuse_capture",
    "replay_demo",
]
