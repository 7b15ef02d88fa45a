"""The NAVSIM/OpenScene source adapter: log pickles → checked records → ingest tables."""
