"""PDMS / EPDMS sub-scores, one module each: a pure function of a
:class:`~clear_data.pdm.scoring.batch.SimulatedBatch` returning a
:class:`~clear_data.pdm.scoring.batch.MetricResult` (value and first-failure step per proposal).

Which sub-scores a metric version uses, with what weight, is data in :mod:`clear_data.pdm.versions`.
Extended comfort is the exception: it compares two batches (consecutive scenes).
"""
