"""Training data: streaming parquet readers."""

from clear_models.data.loader import POSITION_KEY, VALID_SUFFIX, ParquetStream, Unit, collate, column_to_numpy, deal_units

__all__ = ["POSITION_KEY", "VALID_SUFFIX", "ParquetStream", "Unit", "collate", "column_to_numpy", "deal_units"]
