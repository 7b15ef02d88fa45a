"""Runnable jobs, one module per pipeline stage; ``clear-data <stage>`` calls ``<module>.run``."""
