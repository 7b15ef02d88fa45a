"""clear_models: training-side code of CLEAR (data loading first; models later)."""
