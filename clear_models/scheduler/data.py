"""The scheduler's labels from the ``labels`` table of one generator's pools: k_opt and every scheme's value."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyarrow.dataset as ds

from clear_data.errors import NoDataError, SchemaError
from clear_data.tables import Dataset


@dataclass(frozen=True)
class SchemeLabels:
    tokens: list[str]  # S scenes, by token
    k_opt: np.ndarray  # (S,) int64 scheme ids
    values: np.ndarray  # (S, K) float32 value of every scheme on the label metric
    alphas: np.ndarray  # (K,) α of each scheme
    sizes: np.ndarray  # (K,) N of each scheme
    metric: str

    def take(self, rows: np.ndarray) -> "SchemeLabels":
        return SchemeLabels([self.tokens[i] for i in rows], self.k_opt[rows], self.values[rows], self.alphas, self.sizes,
                            self.metric)

    def scheme(self, alpha: float, n: int) -> int:
        hit = np.flatnonzero(np.isclose(self.alphas, alpha) & (self.sizes == n))
        if not len(hit):
            raise NoDataError(f"no scheme (α = {alpha}, N = {n}) in the labels' grid "
                              f"{list(zip(self.alphas.tolist(), self.sizes.tolist()))}")
        return int(hit[0])


def load_scheme_labels(dataset: Dataset, generator: str = "clear-decoder") -> SchemeLabels:
    if not dataset.has_table("labels"):
        raise NoDataError(f"{dataset.root}: no labels; run `clear-data pools --generator {generator}` first")
    table = dataset.read("labels", columns=["scene_token", "label_metric", "k_opt", "scheme_values", "scheme_alpha",
                                            "scheme_n"], filter=ds.field("generator") == generator)
    if not table.num_rows:
        raise NoDataError(f"{dataset.root}: no labels of generator {generator}; run `clear-data pools --generator "
                          f"{generator}` first")
    table = table.sort_by("scene_token")
    alphas = np.asarray(table["scheme_alpha"][0].as_py(), np.float64)
    sizes = np.asarray(table["scheme_n"][0].as_py(), np.int64)
    metrics = set(table.column("label_metric").to_pylist())
    if len(metrics) != 1 or len({len(v) for v in table.column("scheme_values").to_pylist()}) != 1:
        raise SchemaError(f"{dataset.root}: labels of {generator} mix label metrics {sorted(metrics)} or scheme grids; "
                          "rerun `clear-data pools` with one configuration")
    values = np.asarray(table.column("scheme_values").to_pylist(), np.float32)  # (S, K)
    return SchemeLabels(table.column("scene_token").to_pylist(), table.column("k_opt").to_numpy().astype(np.int64),
                        values, alphas, sizes, metrics.pop())
