"""The label commands: score-vocabulary (every scene × every vocabulary entry) and export (GTRS / WoTE / GoalFlow files)."""

from __future__ import annotations

from pathlib import Path

from pipelines.cli.common import dataset_arg, metric_arg, parser, workers_arg


def _add_score_vocabulary(sub):
    p = parser(sub, "score-vocabulary", "PDM sub-scores of every vocabulary entry in every scene → table vocabulary_scores",
               description="PDM sub-scores of every vocabulary entry in every scene → table vocabulary_scores (one row per "
                           "scene, (K,) lists),\npartition setting=<metric>-<progress mode>-hf_<on|off>-ec_<option>-k<K>; "
                           "settings coexist, each shard (log × setting) is resumable.\n"
                           "GTRS / ZTRS / Hydra-MDP labels: --metric epdms --progress-mode gen_gt --rule ztrs; WoTE: --metric "
                           "pdms --progress-mode pool --rule wote; GoalFlow: --metric pdms (goal DAC).\n"
                           "A 10 Hz vocabulary (K x 40 x 3) is scored from its own 40 poses; goal points (K x 3) get goal_dac "
                           "only.")
    dataset_arg(p)
    metric_arg(p, "epdms")
    p.add_argument("--progress-mode", choices=("official", "gen_gt", "pool"), default="official",
                   help="EP normalisation: official = each entry paired with PDM-Closed (NAVSIM); gen_gt = masked progress / "
                        "max(own, PDM-Closed's), 1 below 5 m (GTRS/ZTRS PROGRESS_MODE=gen_gt); pool = over the K entries "
                        "together (WoTE)")
    p.add_argument("--vocabulary-size", type=int, default=None, help="K of the vocabulary to score (default: the largest)")
    workers_arg(p)
    p.add_argument("--backend", choices=("loky", "ray"), default="loky", help="ray: connect to RAY_ADDRESS or start a local Ray")
    p.add_argument("--human-filter", choices=("on", "off"), default="on", help="epdms: the human penalty filter")
    p.add_argument("--ec", choices=("none", "same-entry", "expert"), default="none",
                   help="epdms extended comfort against: none = NaN, EPDMS over 14 (the GTRS/ZTRS pdm_score); same-entry = "
                        "the same entry in the preceding scene; expert = the preceding scene's expert future")
    p.add_argument("--rule", choices=("navsim", "ztrs", "wote"), default="navsim",
                   help="how sub-scores become the stored score: navsim = the official evaluation (filter, then aggregate); "
                        "ztrs = ZTRS pdm_score_full_v2 (score from before the filter, ones where the human's own score is 0); "
                        "wote = WoTE's NAVSIM v1.0 scorer (DDC multiplicative, / 12; needs --metric pdms --progress-mode pool)")
    p.add_argument("--scenes-per-file", type=int, default=64, help="scenes per part file (bounds a worker's memory)")
    p.set_defaults(func=_score_vocabulary)


def _score_vocabulary(args) -> int:
    from pipelines.score_vocabulary import ScoreVocabularyConfig, run

    summary = run(ScoreVocabularyConfig(args.dataset, args.metric, args.progress_mode, args.vocabulary_size,
                                        args.human_filter == "on", args.ec, args.rule, args.workers, args.backend,
                                        args.scenes_per_file))
    print(summary.render())
    return summary.exit_code


def _add_export(sub):
    p = parser(sub, "export", "vocabulary labels (or pools) in the files GTRS / ZTRS / Hydra-MDP, WoTE or GoalFlow load",
               description="Vocabulary labels (or pools) in the files the field's training code loads, at its default "
                           "config paths under --out DIR:\n"
                           "  gtrs:     traj_pdm_v2/ori/navtrain_{K}.pkl (token → 9 keys of (K,) float16) + traj_final/{K}.npy "
                           "(K x 40 x 3 float32, 10 Hz)\n"
                           "  wote:     dataset/extra_data/planning_vb/formatted_pdm_score_{K}.npy (np.save of token → {valid, "
                           "trajectory_scores}) + trajectory_anchors_{K}.npy\n"
                           "  goalflow: dac_label/{token}.gz.npz (array1: (K,) DAC) + data/cluster_points_{K}_.npy (goal points)\n"
                           "--source pools: K = a scene's pool, plus trajectories_{K}.pkl (token → its (K, 8, 3) poses).")
    dataset_arg(p)
    p.add_argument("--format", required=True, choices=("gtrs", "wote", "goalflow"), help="the consumer's layout")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--source", choices=("vocabulary", "pools"), default="vocabulary",
                   help="vocabulary_scores (score-vocabulary) or the pools' candidates table")
    p.add_argument("--shards", type=int, default=1, help="gtrs / wote: N files of contiguous tokens (_sub1 … _subN)")
    p.add_argument("--setting", default=None,
                   help="vocabulary_scores setting, e.g. epdms-gen_gt-hf_on-ec_none-ztrs-k8192 (default: the only one of "
                        "the format's metric, preferring its own generator's EP mode, filter, EC and rule)")
    p.add_argument("--metric", default=None, metavar="pdms|epdms",
                   help="labels of this metric (default: gtrs epdms, wote pdms, goalflow whichever exists)")
    p.add_argument("--split", default=None, help="only this split's scenes")
    p.add_argument("--generator", default=None, help="--source pools: the generator's pools (when several are present)")
    p.set_defaults(func=_export)


def _export(args) -> int:
    from pipelines.export import ExportConfig, run

    summary = run(ExportConfig(args.dataset, args.format, args.out, args.source, args.shards, args.setting, args.metric,
                               args.split, args.generator))
    print(summary.render())
    return summary.exit_code


COMMANDS = (_add_score_vocabulary, _add_export)
