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


def compare_generators(dataset: Dataset, generators: list[str], out: Path, metric: str = "pdms") -> Path:
    """``pools_compare.png``: per generator, over the scenes every one of them pooled, the k_opt histogram
    and the mean best-of-N ``metric`` by (α, N) — the decoder's pools beside drift-pca's and the baselines'."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    con = connect(dataset)
    marks = ", ".join("?" * len(generators))
    common = f"""scene_token IN (SELECT scene_token FROM labels WHERE generator IN ({marks})
                 GROUP BY scene_token HAVING count(DISTINCT generator) = {len(generators)})"""
    cells = con.execute(f"""SELECT generator, alpha, n, avg({metric}_max), count(*) FROM schemes
                            WHERE generator IN ({marks}) AND {common} GROUP BY ALL ORDER BY generator, n, alpha""",
                        generators * 2).fetchall()
    k_opt = con.execute(f"""SELECT generator, k_opt_alpha, k_opt_n, count(*) FROM labels WHERE generator IN ({marks})
                            AND {common} GROUP BY ALL""", generators * 2).fetchall()
    fig, (left, right) = plt.subplots(1, 2, figsize=(12, 4.2))
    for g in generators:
        rows = [r for r in cells if r[0] == g]
        for n in sorted({r[2] for r in rows}):
            line = [r for r in rows if r[2] == n]
            right.plot([r[1] for r in line], [r[3] for r in line], marker="o", label=f"{g}, N = {n}")
    schemes = sorted({(r[1], r[2]) for r in cells if r[0] in generators}, key=lambda s: (s[1], s[0]))
    width = 0.8 / len(generators)
    for i, g in enumerate(generators):
        counts = {(a, n): c for gg, a, n, c in k_opt if gg == g}
        total = max(sum(counts.values()), 1)
        left.bar(np.arange(len(schemes)) + i * width, [counts.get(s, 0) / total for s in schemes], width, label=g)
    left.set_xticks(np.arange(len(schemes)) + 0.4 - width / 2, [f"α{a:g}/N{n}" for a, n in schemes], rotation=90, fontsize=7)
    left.set_ylabel("share of scenes with this k_opt")
    left.legend(fontsize=8)
    right.set_xlabel("α")
    right.set_ylabel(f"mean best-of-N {metric}")
    right.legend(fontsize=7)
    scenes = max((r[4] for r in cells), default=0)
    fig.suptitle(f"pools of {', '.join(generators)} over the same {scenes} scenes", fontsize=10)
    fig.tight_layout()
    path = Path(out) / "pools_compare.png"
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
