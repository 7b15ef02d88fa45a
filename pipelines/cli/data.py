"""The data commands: synth, ingest, sql, info, metric-cache, score, vocabulary, positives, pca, pools, demo."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pipelines.cli.common import dataset_arg, metric_arg, parser, workers_arg


# -- synth, ingest -------------------------------------------------------------------------------
def _add_synth(sub):
    p = parser(sub, "synth", "write a synthetic NAVSIM-format world: nuPlan map GeoPackages and log pickles")
    p.add_argument("--out", type=Path, required=True, help="world directory (maps/, navsim_logs/)")
    p.add_argument("--logs", type=int, default=8, help="logs to write (27 scenes each)")
    p.add_argument("--seed", type=int, default=0, help="same seed, same bytes")
    workers_arg(p)
    _images(p)
    p.set_defaults(func=_synth)


def _images(p) -> None:
    p.add_argument("--no-images", dest="images", action="store_false",
                   help="skip the camera JPEGs (nothing up to `pools` reads them)")
    p.add_argument("--image-size", type=_size, default="1920x1080", metavar="WxH",
                   help="camera image size; the logs' cam_intrinsic is scaled to match")
    p.add_argument("--cameras", type=lambda s: tuple(s.split(",")), default="CAM_F0,CAM_L0,CAM_R0",
                   metavar="CAM,...", help="cameras to render")


def _size(text: str) -> tuple[int, int]:
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, e.g. 640x360, got {text!r}") from None
    return width, height


def _synth(args) -> int:
    from pipelines.synth import SynthConfig, run

    print(run(SynthConfig(out=args.out, logs=args.logs, seed=args.seed, workers=args.workers, images=args.images,
                          image_size=args.image_size, cameras=args.cameras)))
    return 0


def _add_ingest(sub):
    p = parser(sub, "ingest", "NAVSIM logs + nuPlan maps → frames, agents, traffic_lights, scenes, map_* tables")
    p.add_argument("--navsim-logs", type=Path, required=True, help="folder searched recursively for *.pkl")
    p.add_argument("--maps-root", type=Path, required=True, help="folder holding nuplan-maps-v1.0.json")
    p.add_argument("--out", type=Path, required=True, help="dataset directory")
    p.add_argument("--split", default=None, help="split name (default: each log's folder name)")
    workers_arg(p)
    p.add_argument("--frame-interval", type=int, default=1, help="scene window stride in frames (NAVSIM navtrain/navtest: 1)")
    p.add_argument("--tokens", type=Path, default=None, help="file with one scene token per line to keep")
    p.add_argument("--add", action="store_true", help="allow logs from a second source folder in the same dataset")
    p.add_argument("--sensor-blobs", type=Path, default=None,
                   help="camera images root, <dir>/<split>/<data_path> (default: sensor_blobs/ beside navsim_logs/)")
    p.set_defaults(func=_ingest)


def _ingest(args) -> int:
    from clear_data.errors import NoDataError
    from clear_data.navsim.scenes import SceneFilter
    from pipelines.ingest import IngestConfig, run

    tokens = None
    if args.tokens is not None:
        try:
            tokens = frozenset(t.strip() for t in args.tokens.read_text().split() if t.strip())
        except OSError as exc:
            raise NoDataError(f"--tokens {args.tokens}: {exc.strerror}") from None
    summary = run(IngestConfig(args.navsim_logs, args.maps_root, args.out, args.split, args.workers,
                               SceneFilter(frame_interval=args.frame_interval, tokens=tokens), add=args.add,
                               sensor_blobs=args.sensor_blobs))
    print(summary.render())
    return summary.exit_code


# -- reading a dataset ---------------------------------------------------------------------------
def _add_sql(sub):
    p = parser(sub, "sql", "run SQL over a dataset (one duckdb view per table, plus scene_frames, scene_agents, "
                            "drivable_areas)")
    dataset_arg(p)
    p.add_argument("query", help="a duckdb SELECT, e.g. \"SELECT count(*) FROM scenes\"")
    p.add_argument("--format", choices=("table", "csv", "json"), default="table", help="output format")
    p.add_argument("--max-rows", type=int, default=50, help="rows printed in table format")
    p.set_defaults(func=_sql)


def _sql(args) -> int:
    from clear_data.tables.dataset import Dataset
    from clear_data.tables.sql import query

    result = query(Dataset(args.dataset), args.query)
    if args.format == "table":
        import duckdb

        duckdb.from_arrow(result).show(max_rows=args.max_rows, max_width=160)
    else:
        import pyarrow.csv as pacsv

        if args.format == "csv":
            pacsv.write_csv(result, sys.stdout.buffer)
        else:
            import json

            for row in result.to_pylist():
                sys.stdout.write(json.dumps(row, default=str) + "\n")
    return 0


def _add_info(sub):
    p = parser(sub, "info", "tables, declared schemas, row counts and unfinished stages of a dataset")
    dataset_arg(p)
    p.add_argument("--brief", action="store_true", help="tables and row counts only, no column listing")
    p.add_argument("--verify", action="store_true",
                   help="also hash every committed file against the sha256 its marker recorded (reads every byte); "
                        "exit code 1 when one differs")
    p.set_defaults(func=_info)


def _info(args) -> int:
    from clear_data.tables.dataset import Dataset
    from clear_data.tables.info import describe, verify_report

    dataset = Dataset(args.dataset)
    if args.verify:
        report, ok = verify_report(dataset)
        if not ok:  # the description would refuse the changed shards: say what changed and stop
            print(report)
            return 1
    print(describe(dataset, schemas=not args.brief))
    if args.verify:
        print(report)
    return 0


# -- scoring ---------------------------------------------------------------------------------------
def _add_metric_cache(sub):
    p = parser(sub, "metric-cache", "PDM-Closed reference, drivable map and ground-truth observation per scene")
    dataset_arg(p)
    p.add_argument("--version", "--metric", dest="version", default="pdms", metavar="pdms|epdms",
                   help="pdms → table metric_cache_v1 (alias navsim_v1), epdms → metric_cache_v2 (alias navsim_v2); "
                        "the two coexist")
    workers_arg(p)
    p.set_defaults(func=_metric_cache)


def _metric_cache(args) -> int:
    from clear_data.pdm.versions import metric_version
    from pipelines.metric_cache import MetricCacheConfig, run

    summary = run(MetricCacheConfig(args.dataset, args.version, args.workers))
    print(summary.render([metric_version(args.version).cache_table, "failures"]))
    return 1 if summary.failed else 0


def _add_score(sub):
    p = parser(sub, "score", "PDM-score candidate trajectories: parquet in (scene_token, candidate_id, poses), parquet out",
                description="PDM-score candidate trajectories: parquet in (scene_token, candidate_id, poses 8 x [x, y, "
                            "heading]), parquet out.\nWith --navsim-logs and --maps-root the logs are ingested into "
                            "<out dir>/.clear_data_cache/<key>/ (reused by the next call with the same folders);\n"
                            "--dataset reuses a dataset you ingested yourself.")
    p.add_argument("--navsim-logs", type=Path, help="folder searched recursively for *.pkl (as for ingest)")
    p.add_argument("--maps-root", type=Path, help="folder holding nuplan-maps-v1.0.json")
    p.add_argument("--dataset", type=Path, help="an ingested dataset (and its metric cache) instead of the two folders")
    p.add_argument("--candidates", type=Path, required=True, help="parquet: scene_token, candidate_id, poses")
    p.add_argument("--out", type=Path, required=True, help="output parquet (schemas/scores_<metric>.toml)")
    workers_arg(p)
    metric_arg(p, "pdms")
    p.add_argument("--human-filter", choices=("on", "off"), default="on", help="epdms: the human penalty filter")
    p.add_argument("--ec-pairs", choices=("same-id",), default=None,
                   help="epdms: extended comfort of candidate k against candidate k of the preceding scene of the log")
    p.set_defaults(func=_score)


def _score(args) -> int:
    from pipelines.score import ScoreConfig, run

    summary = run(ScoreConfig(args.candidates, args.out, args.navsim_logs, args.maps_root, args.dataset, args.workers,
                              args.metric, args.human_filter == "on", args.ec_pairs))
    print(summary.render())
    return summary.exit_code


# -- split ---------------------------------------------------------------------------------------
def _add_split(sub):
    p = parser(sub, "split", "give every log a role in CLEAR's data phases → table splits",
               description="Give every ingested log one role → table splits: generative (vocabulary, PCA, VAE, decoder),\n"
                           "cognitive (QA → LLM), contrastive (decoder-made pools → scheduler, scorer), validation (model\n"
                           "selection) and test (plan / evaluate / report only). Defaults: pipelines/configs/splits.toml\n"
                           "(fractions of the logs; [logs] lists and [sql] WHERE clauses over scenes assign roles explicitly).")
    dataset_arg(p)
    p.add_argument("--config", type=Path, default=None, help="a TOML layered over pipelines/configs/splits.toml")
    p.add_argument("--seed", type=int, default=None, help="seed of the draw over the logs (default: from the config)")
    p.set_defaults(func=_split)


def _split(args) -> int:
    from pipelines.split import SplitConfig, run

    print(run(SplitConfig(args.dataset, args.config, args.seed)).render())
    return 0


# -- trajectory space, pools -------------------------------------------------------------------
def _add_vocabulary(sub):
    p = parser(sub, "vocabulary", "k-means vocabulary of expert futures, or an imported vocabulary file → table vocabulary",
               description="k-means vocabulary of expert futures → table vocabulary (partition size=K).\n"
                           "--import FILE reads the field's vocabularies instead: GTRS/ZTRS traj_final/{K}.npy (K x 40 x 3, "
                           "10 Hz), WoTE/Hydra anchors (K x 8 x 3, 2 Hz), any (K, 4*hz, 3) .npy or a .parquet with a poses "
                           "column;\nthe 2 Hz poses (t = 0.5 .. 4 s) are what every stage scores, the source poses are kept.")
    dataset_arg(p)
    p.add_argument("--size", type=int, default=None,
                   help="number of entries K (k-means default 4096; the field uses 4096, 8192 or 16384); with --import: "
                        "the file's K, checked if given")
    p.add_argument("--split", action="append", default=None, help="scenes split to cluster (repeatable; default all)")
    p.add_argument("--seed", type=int, default=0, help="k-means++ seed")
    p.add_argument("--max-iter", type=int, default=30, help="Lloyd iterations at most")
    p.add_argument("--import", dest="import_file", type=Path, default=None, metavar="FILE",
                   help="read this vocabulary file (.npy or .parquet) instead of clustering")
    p.add_argument("--hz", type=int, choices=(10, 2), default=None,
                   help="pose rate of the --import file (default: 40 poses → 10, 8 poses → 2)")
    p.set_defaults(func=_vocabulary)


def _vocabulary(args) -> int:
    from pipelines.vocabulary import VocabularyConfig, run

    splits = tuple(args.split) if args.split else None
    size = args.size if args.size is not None or args.import_file is not None else 4096
    print(run(VocabularyConfig(args.dataset, size, splits, args.seed, args.max_iter, import_file=args.import_file,
                               hz=args.hz)).render())
    return 0


def _add_positives(sub):
    p = parser(sub, "positives", "feasible vocabulary entries per scene, spread by farthest-point sampling → tables "
                                  "positives, positive_sets")
    dataset_arg(p)
    p.add_argument("--vocabulary-size", type=int, default=None, help="K of the vocabulary to score (default: the largest)")
    p.add_argument("--max-positives", type=int, default=32, help="P, positives kept per scene")
    p.add_argument("--seed", type=int, default=0, help="seeds each scene's FPS start (with its token)")
    p.add_argument("--metric", default=None, metavar="pdms|epdms",
                   help="metric of the gates (default: whichever metric cache exists, pdms when both)")
    workers_arg(p)
    p.add_argument("--min-nc", type=float, default=1.0, help="gate: no at-fault collision at least")
    p.add_argument("--min-dac", type=float, default=1.0, help="gate: drivable area compliance at least")
    p.add_argument("--min-ddc", type=float, default=1.0, help="gate: driving direction compliance at least")
    p.add_argument("--min-progress", type=float, default=0.0, help="gate: m along the PDM-Closed centreline, exceeded")
    p.set_defaults(func=_positives)


def _positives(args) -> int:
    from clear_data.positives import AdmissionThresholds
    from pipelines.positives import PositivesConfig, run

    thresholds = AdmissionThresholds(args.min_nc, args.min_dac, args.min_ddc, args.min_progress)
    summary = run(PositivesConfig(args.dataset, args.vocabulary_size, args.max_positives, args.workers, args.seed,
                                  thresholds=thresholds, metric=args.metric))
    print(summary.render())
    return summary.exit_code


def _add_pca(sub):
    p = parser(sub, "pca", "PCA basis of the generative logs' expert futures (errors on the validation logs) → table pca_basis")
    dataset_arg(p)
    p.add_argument("--split", action="append", default=None, help="scenes split to fit on (repeatable; default all)")
    p.add_argument("--variance-target", type=float, default=0.995, help="smallest explained-variance share kept")
    p.add_argument("--components", type=int, default=None, help="fixed component count (overrides the target)")
    p.add_argument("--heading-scale", type=float, default=10.0, help="metres per radian of heading in the fit")
    p.set_defaults(func=_pca)


def _pca(args) -> int:
    from pipelines.pca import PcaConfig, run

    splits = tuple(args.split) if args.split else None
    print(run(PcaConfig(args.dataset, splits, args.variance_target, args.components, args.heading_scale)).render())
    return 0


def _add_pools(sub):
    p = parser(sub, "pools", "candidate pools per scene and scheme, PDM-scored, with k_opt labels → tables candidates, "
                              "schemes, labels")
    dataset_arg(p)
    p.add_argument("--generator", default=None,
                   help="drift-pca (default, pipelines/configs/pools.toml) | clear-decoder | vocabulary | constant-velocity")
    p.add_argument("--checkpoint", type=Path, default=None,
                   help="clear-decoder: its run directory (default DATASET/models/decoder/default)")
    p.add_argument("--scenes", default=None, help="SQL WHERE clause over the scenes table, e.g. \"log_name LIKE '2021.05%%'\"")
    p.add_argument("--roles", type=lambda s: tuple(s.split(",")), default=None, metavar="ROLE,...",
                   help="only the logs of these roles of the splits table, e.g. contrastive,validation,test (default: "
                        "every log; clear-decoder never pools the logs its decoder trained on)")
    workers_arg(p)
    p.add_argument("--backend", choices=("loky", "ray"), default="loky", help="ray: connect to RAY_ADDRESS or start a local Ray")
    p.add_argument("--metric", "--metrics", dest="metric", default=None, metavar="pdms|epdms|both",
                   help="metric(s) to score with (default pdms, from the config file)")
    p.add_argument("--config", type=Path, default=None, help="a pools TOML layered over pipelines/configs/pools.toml")
    p.add_argument("--figures", type=Path, default=None, help="write pools_*.png and per-scene BEV PNGs here")
    p.add_argument("--device", default=None, metavar="cpu|cuda|cuda:N",
                   help="clear-decoder: where the decoder runs (default cpu; cuda needs --workers 1)")
    p.set_defaults(func=_pools)


def _pools(args) -> int:
    from pipelines.pools import PoolsConfig, run

    if args.device is not None:
        from clear_data.errors import ConfigError
        from clear_models.device import check_device

        if check_device(args.device).type == "cuda" and args.workers > 1:
            raise ConfigError(f"--device {args.device} runs the decoder in this process; use --workers 1")
    config = PoolsConfig.from_toml(args.dataset, args.config, generator=args.generator, checkpoint=args.checkpoint,
                                   device=args.device,
                                   scenes=args.scenes, roles=args.roles,
                                   workers=args.workers, backend=args.backend, metric=args.metric, figures_dir=args.figures)
    summary = run(config)
    print(summary.render())
    return summary.exit_code


# -- demo ------------------------------------------------------------------------------------------
def _add_demo(sub):
    p = parser(sub, "demo", "synthesize a small NAVSIM-format world and run every stage on it")
    p.add_argument("--out", type=Path, default=Path("demo_out"), help="where the world, dataset and figures go")
    p.add_argument("--logs", type=int, default=20, help="logs of the synthetic world (>= 5: one per role of the split)")
    p.add_argument("--seed", type=int, default=0, help="world seed")
    p.add_argument("--workers", type=int, default=2, help="worker processes")
    p.add_argument("--quick", action="store_true",
                   help="one epoch per network, no camera images, N = 16 pools: every stage runs in a few minutes, nothing is learned")
    p.set_defaults(func=_demo)


def _demo(args) -> int:
    from pipelines.demo import DemoConfig, run

    return run(DemoConfig(out=args.out, logs=args.logs, seed=args.seed, workers=args.workers, quick=args.quick))


COMMANDS = (_add_demo, _add_synth, _add_ingest, _add_sql, _add_info, _add_metric_cache, _add_score, _add_split, _add_vocabulary,
            _add_positives, _add_pca, _add_pools)
