"""What the pool tables say, for people: the k_opt histogram, the summary figures and BEV pictures.

Reads the committed ``candidates`` / ``schemes`` / ``labels`` tables (and a metric cache for the
map) through the dataset's SQL views; draws with :mod:`clear_data.pools.figures`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.compute as pc
import pyarrow.dataset as pds

from clear_data.errors import NoDataError
from clear_data.pdm.cache.table import caches_from_table
from clear_data.pools.figures import (
    BevScene,
    SchemeScores,
    SchemeSummary,
    draw_bev,
    draw_k_opt_histogram,
    draw_score_distribution,
    draw_summary,
)
from clear_data.tables import Dataset
from clear_data.tables.codecs import list_array_to_numpy
from clear_data.tables.sql import connect


def scheme_labels(dataset: Dataset, generator: str) -> tuple[str, ...]:
    """"α=0.2 N=64" per scheme id, from the schemes table of one generator's pools."""
    rows = connect(dataset).execute("SELECT DISTINCT scheme_id, alpha, n FROM schemes WHERE generator = ? ORDER BY scheme_id",
                                    [generator]).fetchall()
    return tuple(f"α={a:g} N={n}" for _, a, n in rows)


def k_opt_histogram(dataset: Dataset, generator: str) -> list[tuple[int, float, int, int]]:
    """(k_opt, α, N, scenes) for every scheme that is some scene's k_opt, by scheme id."""
    return connect(dataset).execute("""SELECT k_opt, k_opt_alpha, k_opt_n, count(*) FROM labels WHERE generator = ?
                                       GROUP BY ALL ORDER BY k_opt""", [generator]).fetchall()


def render_k_opt(dataset: Dataset, generator: str) -> str:
    rows = k_opt_histogram(dataset, generator)
    total = sum(r[3] for r in rows)
    cells = ", ".join(f"α={a:g} N={n}: {c} ({100 * c / total:.0f}%)" for _, a, n, c in rows)
    return f"k_opt over {total} scenes ({generator}): {cells}"


def draw_figures(dataset: Dataset, out: Path, generator: str, scenes: int = 4, color_by: str = "score") -> list[Path]:
    """``pools_summary.png``, ``pools_scores.png``, ``pools_k_opt.png`` and BEV PNGs of the first ``scenes``
    pooled scenes (by token) of one generator's pools into ``out``."""
    con = connect(dataset)
    mine = pds.field("generator") == generator
    metric, rule = con.execute("SELECT label_metric, k_opt_rule FROM labels WHERE generator = ? LIMIT 1",
                               [generator]).fetchall()[0]
    cells = con.execute(f"""SELECT n, alpha, avg({metric}_mean), avg({metric}_max), avg(diversity_m), avg(expert_distance_m),
                        count(DISTINCT scene_token) FROM schemes WHERE generator = ? GROUP BY n, alpha ORDER BY n, alpha""",
                        [generator]).fetchnumpy()
    columns = list(cells.values())
    summary = SchemeSummary(np.asarray(columns[0]), *(np.asarray(c, dtype=np.float64) for c in columns[1:6]),
                            metric=metric, scenes=int(np.max(columns[6])))
    labels = scheme_labels(dataset, generator)
    scores = dataset.read("candidates", columns=["scheme_id", metric], filter=mine)
    paths = [draw_summary(summary, Path(out) / "pools_summary.png"),
             draw_score_distribution(SchemeScores(scores.column("scheme_id").to_numpy(),
                                                  scores.column(metric).to_numpy(zero_copy_only=False), labels, metric),
                                     Path(out) / "pools_scores.png"),
             draw_k_opt_histogram(dataset.read("labels", columns=["k_opt"], filter=mine).column("k_opt").to_numpy(), labels,
                                  Path(out) / "pools_k_opt.png", rule)]
    chosen = con.execute("""SELECT l.scene_token, l.log_name, l.split, s.future_poses FROM labels l
                            JOIN scenes s USING (scene_token) WHERE l.generator = ? ORDER BY l.scene_token LIMIT ?""",
                         [generator, scenes]).fetchall()
    for token, log, split, future in chosen:
        cand = dataset.read("candidates", columns=["poses", "alpha", metric],
                            filter=(pds.field("scene_token") == token) & mine)
        cache = _scene_cache(dataset, split, log, token)
        obs = cache.observation
        here = obs.present[0]
        agents = np.stack([obs.x[0, here], obs.y[0, here], obs.heading[0, here], obs.length[here], obs.width[here]], axis=-1)
        scene = BevScene(token, cache.ego.rear_axle, cache.drivable.polygons, agents, np.asarray(future, dtype=np.float64),
                         list_array_to_numpy(cand.column("poses"), (8, 3), "candidates.poses"), cand.column("alpha").to_numpy(),
                         cand.column(metric).to_numpy(zero_copy_only=False), metric)
        paths.append(draw_bev(scene, Path(out) / f"bev_{token}.png", color_by=color_by))
    return paths


def _scene_cache(dataset: Dataset, split: str, log: str, token: str):
    """The scene's metric cache (either version: both hold the map and the agents)."""
    for table in ("metric_cache_v1", "metric_cache_v2"):
        if dataset.shard_path(table, log, {"split": split}).is_file():
            rows = dataset.read_shard(table, log, {"split": split})
            rows = rows.filter(pc.equal(rows.column("scene_token"), token))
            if rows.num_rows:
                return caches_from_table(rows)[0]
    raise NoDataError(f"scene {token}: no metric cache row to draw its map from")
