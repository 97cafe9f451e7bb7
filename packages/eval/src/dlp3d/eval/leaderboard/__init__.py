"""Leaderboard tables regenerated from result files (see :func:`build_leaderboard`)."""

from .build import aggregate, build_leaderboard
from .paper import TABLES, paper_rows, table_info

__all__ = ["build_leaderboard", "aggregate", "TABLES", "paper_rows", "table_info"]
