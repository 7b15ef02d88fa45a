"""NAVSIM PDM score, reimplemented batched: metric cache, PDM-Closed, simulator, metrics, aggregation."""
