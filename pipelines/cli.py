"""``clear-data`` command line. Parsing lives here only; every subcommand calls a ``pipelines`` job."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from clear_data.errors import ClearDataError


def _add_synth(sub):
    p = sub.add_parser("synth", help="write a synthetic NAVSIM-format world (maps + log pickles)")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--logs", type=int, default=8)
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=_synth)


def _synth(args) -> int:
    from pipelines.synth import SynthConfig, run

    summary = run(SynthConfig(out=args.out, logs=args.logs, seed=args.seed))
    print(summary)
    return 0


def _add_ingest(sub):
    p = sub.add_parser("ingest", help="NAVSIM logs + nuPlan maps → parquet tables")
    p.add_argument("--navsim-logs", type=Path, required=True, help="searched recursively for *.pkl")
    p.add_argument("--maps-root", type=Path, required=True, help="folder holding nuplan-maps-v1.0.json")
    p.add_argument("--out", type=Path, required=True, help="dataset directory")
    p.add_argument("--split", default=None, help="split name (default: each log's folder name)")
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--frame-interval", type=int, default=1, help="scene window stride in frames (NAVSIM navtrain/navtest: 1)")
    p.add_argument("--tokens", type=Path, default=None, help="file with one scene token per line to keep")
    p.set_defaults(func=_ingest)


def _ingest(args) -> int:
    from clear_data.navsim.scenes import SceneFilter
    from pipelines.ingest import LOG_TABLES, IngestConfig, run

    tokens = None
    if args.tokens is not None:
        tokens = frozenset(t.strip() for t in args.tokens.read_text().split() if t.strip())
    config = IngestConfig(args.navsim_logs, args.maps_root, args.out, args.split, args.workers,
                          SceneFilter(frame_interval=args.frame_interval, tokens=tokens))
    summary = run(config)
    print(summary.render(LOG_TABLES))
    return 1 if summary.failed else 0


def _add_sql(sub):
    p = sub.add_parser("sql", help="run SQL over the dataset's tables (duckdb views)")
    p.add_argument("--dataset", type=Path, required=True)
    p.add_argument("query")
    p.add_argument("--format", choices=("table", "csv", "json"), default="table")
    p.add_argument("--max-rows", type=int, default=50)
    p.set_defaults(func=_sql)


def _sql(args) -> int:
    import polars as pl

    from clear_data.tables import Dataset
    from clear_data.tables.sql import query

    frame = pl.from_arrow(query(Dataset(args.dataset), args.query))
    if args.format == "csv":
        sys.stdout.write(frame.write_csv())
    elif args.format == "json":
        sys.stdout.write(frame.write_json() + "\n")
    else:
        with pl.Config(tbl_rows=args.max_rows, tbl_cols=-1, fmt_str_lengths=40, tbl_width_chars=160):
            print(frame)
    return 0


def _add_info(sub):
    p = sub.add_parser("info", help="tables, schemas and row counts of a dataset")
    p.add_argument("--dataset", type=Path, required=True)
    p.set_defaults(func=_info)


def _info(args) -> int:
    from clear_data.tables import Dataset
    from clear_data.tables.info import describe

    print(describe(Dataset(args.dataset)))
    return 0


def _add_demo(sub):
    p = sub.add_parser("demo", help="synthesize a small world and run every stage on it")
    p.add_argument("--out", type=Path, default=Path("demo_out"))
    p.add_argument("--logs", type=int, default=4)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=2)
    p.set_defaults(func=_demo)


def _demo(args) -> int:
    from pipelines.demo import DemoConfig, run

    return run(DemoConfig(out=args.out, logs=args.logs, seed=args.seed, workers=args.workers))


def _add_vocabulary(sub):
    p = sub.add_parser("vocabulary", help="k-means vocabulary of expert futures → table vocabulary")
    p.add_argument("--dataset", type=Path, required=True)
    p.add_argument("--size", type=int, default=4096, help="number of entries K (the field uses 4096 or 8192)")
    p.add_argument("--split", action="append", default=None, help="scenes split to cluster (repeatable; default all)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-iter", type=int, default=30)
    p.set_defaults(func=_vocabulary)


def _vocabulary(args) -> int:
    from pipelines.vocabulary import VocabularyConfig, run

    splits = tuple(args.split) if args.split else None
    print(run(VocabularyConfig(args.dataset, args.size, splits, args.seed, args.max_iter)).render())
    return 0


def _add_positives(sub):
    p = sub.add_parser("positives", help="feasible vocabulary entries per scene, spread by FPS → tables positives, positive_sets")
    p.add_argument("--dataset", type=Path, required=True)
    p.add_argument("--vocabulary-size", type=int, default=None, help="K of the vocabulary to score (default: the largest present)")
    p.add_argument("--max-positives", type=int, default=32, help="P, positives kept per scene")
    p.add_argument("--seed", type=int, default=0, help="seeds each scene's FPS start (with its token)")
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--min-nc", type=float, default=1.0)
    p.add_argument("--min-dac", type=float, default=1.0)
    p.add_argument("--min-ddc", type=float, default=1.0)
    p.add_argument("--min-progress", type=float, default=0.0, help="m along the PDM-Closed centreline; progress must exceed it")
    p.set_defaults(func=_positives)


def _positives(args) -> int:
    from clear_data.positives import AdmissionThresholds
    from pipelines.positives import PositivesConfig, run

    thresholds = AdmissionThresholds(args.min_nc, args.min_dac, args.min_ddc, args.min_progress)
    summary = run(PositivesConfig(args.dataset, args.vocabulary_size, args.max_positives, args.workers, args.seed,
                                  thresholds=thresholds))
    print(summary.render())
    return 1 if summary.failed else 0


def _add_pools(sub):
    p = sub.add_parser("pools", help="candidate pools per scene and scheme, PDM-scored, with k_opt labels")
    p.add_argument("--dataset", type=Path, required=True)
    p.add_argument("--generator", default=None, help="registered generator (default: drift-pca, pipelines/configs/pools.toml)")
    p.add_argument("--scenes", default=None, help="SQL WHERE clause over the scenes table, e.g. \"log_name LIKE '2021.05%%'\"")
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--backend", choices=("loky", "ray"), default="loky", help="ray: connect to RAY_ADDRESS or start a local Ray")
    p.add_argument("--metrics", choices=("pdms", "epdms", "both"), default=None, help="default pdms (NAVSIM v1.1)")
    p.add_argument("--config", type=Path, default=None, help="pools TOML (default pipelines/configs/pools.toml)")
    p.add_argument("--figures", type=Path, default=None, help="write per-scene BEV PNGs and pools_summary.png here")
    p.set_defaults(func=_pools)


def _pools(args) -> int:
    from pipelines.pools import PoolsConfig, run

    config = PoolsConfig.from_toml(args.dataset, args.config, generator=args.generator, scenes=args.scenes,
                                   workers=args.workers, backend=args.backend, metrics=args.metrics, figures_dir=args.figures)
    summary = run(config)
    print(summary.render())
    return summary.exit_code


def _add_pca(sub):
    p = sub.add_parser("pca", help="PCA basis of expert futures → table pca_basis")
    p.add_argument("--dataset", type=Path, required=True)
    p.add_argument("--split", action="append", default=None, help="scenes split to fit on (repeatable; default all)")
    p.add_argument("--variance-target", type=float, default=0.995)
    p.add_argument("--components", type=int, default=None, help="fixed component count (overrides the target)")
    p.add_argument("--heading-scale", type=float, default=10.0, help="metres per radian of heading in the fit")
    p.add_argument("--heldout-fraction", type=float, default=0.1)
    p.set_defaults(func=_pca)


def _pca(args) -> int:
    from pipelines.pca import PcaConfig, run

    splits = tuple(args.split) if args.split else None
    config = PcaConfig(args.dataset, splits, args.variance_target, args.components, args.heading_scale, args.heldout_fraction)
    print(run(config).render())
    return 0


def _add_metric_cache(sub):
    p = sub.add_parser("metric-cache", help="PDM-Closed reference, drivable map and GT observation per scene")
    p.add_argument("--dataset", type=Path, required=True)
    p.add_argument("--version", default="pdms",
                   help="pdms (NAVSIM v1.1, alias navsim_v1) or epdms (NAVSIM v2, alias navsim_v2); the two caches coexist")
    p.add_argument("--workers", type=int, default=1)
    p.set_defaults(func=_metric_cache)


def _metric_cache(args) -> int:
    from clear_data.pdm.versions import metric_version
    from pipelines.metric_cache import MetricCacheConfig, run

    summary = run(MetricCacheConfig(args.dataset, args.version, args.workers))
    print(summary.render([metric_version(args.version).cache_table, "failures"]))
    return 1 if summary.failed or summary.rows("failures") else 0


def _add_score(sub):
    p = sub.add_parser("score", help="PDM-score candidate trajectories (parquet in, parquet out)")
    p.add_argument("--navsim-logs", type=Path, help="searched recursively for *.pkl (as for ingest)")
    p.add_argument("--maps-root", type=Path, help="folder holding nuplan-maps-v1.0.json")
    p.add_argument("--dataset", type=Path, help="reuse an ingested dataset and its metric cache instead")
    p.add_argument("--candidates", type=Path, required=True, help="scene_token, candidate_id, poses (8 x [x, y, heading])")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--metric", choices=("pdms", "epdms"), default="pdms",
                   help="pdms: NAVSIM v1.1 PDMS; epdms: NAVSIM v2 one-stage EPDMS")
    p.add_argument("--human-filter", choices=("on", "off"), default="on", help="epdms: the human penalty filter")
    p.add_argument("--ec-pairs", choices=("same-id",), default=None,
                   help="epdms: EC of candidate k against candidate k of the preceding adjacent scene of the log")
    p.set_defaults(func=_score)


def _score(args) -> int:
    import numpy as np

    from pipelines.score import ScoreConfig, run

    table = run(ScoreConfig(args.candidates, args.out, args.navsim_logs, args.maps_root, args.dataset,
                            args.workers, args.metric, args.human_filter == "on", args.ec_pairs))
    valid = np.asarray(table.column("valid"))
    metric = table.column(args.metric).to_numpy(zero_copy_only=False)
    print(f"score: {len(valid)} candidates, {int(valid.sum())} scored, mean {args.metric} "
          f"{np.nanmean(metric) if valid.any() else float('nan'):.4f} → {args.out}")
    return 0 if valid.all() else 1


SUBCOMMANDS = (_add_demo, _add_synth, _add_ingest, _add_sql, _add_info, _add_metric_cache, _add_score, _add_vocabulary, _add_positives, _add_pca, _add_pools)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="clear-data", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    for add in SUBCOMMANDS:
        add(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ClearDataError as exc:
        print(f"clear-data {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
