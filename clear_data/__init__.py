"""clear-data: NAVSIM logs → scored, queryable training tables for the CLEAR planner."""

__version__ = "0.2.0"
