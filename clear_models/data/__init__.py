"""Training data: streaming parquet readers, typed batches (batch.py), the scene index (scenes.py), memories (memory.py)."""

from clear_models.data.loader import POSITION_KEY, VALID_SUFFIX, ParquetStream, Unit, collate, column_to_numpy, deal_units

__all__ = ["POSITION_KEY", "VALID_SUFFIX", "ParquetStream", "Unit", "collate", "column_to_numpy", "deal_units"]
