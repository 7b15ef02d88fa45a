"""What a vocabulary label was made with: metric version, EP mode, human filter, EC option, label rule.

The field's label files differ in exactly these choices (GTRS/ZTRS: EPDMS, gen_gt, filter on, no
EC, ZTRS's filter rule; WoTE: NAVSIM v1.0 PDMS, EP over the vocabulary), so each one is explicit,
recorded in every row and part of the table partition (``setting``), and several settings of one
dataset coexist.

The label rule says how sub-scores become the stored aggregate (``clear_data.labels.rules``):

* ``navsim`` — the official evaluation: the human filter sets the metrics the human fails to 1,
  then the aggregate is computed from the filtered sub-scores;
* ``ztrs`` — ZTRS's ``pdm_score_full_v2`` (the generator of the GTRS/ZTRS pickles): the same
  ones for the sub-scores, but ``pdm_score`` is the aggregate from *before* the filter, replaced by
  ones(K) where the human itself scores 0 (it fails NC, DAC, DDC or TLC);
* ``wote`` — WoTE's NAVSIM v1.0 scorer (``pdm_enums.py``/``pdm_scorer.py`` of WoTE 298957c): DDC is
  multiplicative (in the score and in EP's mask), weights EP 5, TTC 5, comfort 2 (/ 12), EP over
  the K entries together (``--metric pdms --progress-mode pool``).

EC (v2 extended comfort) compares a plan with the previous frame's plan; for a fixed vocabulary
the previous frame's choice is unknown (ZTRS #2: "N² possibilities"). The documented options:

* ``none`` — EC NaN, EPDMS over the other weights (/ 14): the ``pdm_score`` of the GTRS/ZTRS pickles;
* ``same-entry`` — entry k against entry k of the preceding scene (the planner kept its choice);
* ``expert`` — every entry against the preceding scene's expert future (the planner drove as logged).
"""

from __future__ import annotations

from dataclasses import dataclass

from clear_data.errors import ConfigError
from clear_data.labels.progress import PROGRESS_MODES
from clear_data.pdm.versions import MetricVersion, metric_version

EC_MODES = ("none", "same-entry", "expert")
RULES = ("navsim", "ztrs", "wote")


@dataclass(frozen=True)
class LabelSettings:
    metric: str = "epdms"  # pdms | epdms (aliases accepted, stored by the canonical name)
    progress_mode: str = "official"  # official | gen_gt | pool
    human_filter: bool = True  # v2 human penalty filter (official default: on)
    ec: str = "none"  # none | same-entry | expert (epdms only)
    rule: str = "navsim"  # navsim | ztrs | wote: how sub-scores become the stored aggregate

    def __post_init__(self) -> None:
        version = metric_version(self.metric)
        object.__setattr__(self, "metric", version.name)
        if self.progress_mode not in PROGRESS_MODES:
            raise ConfigError(f"--progress-mode must be one of {PROGRESS_MODES}, got {self.progress_mode!r}")
        if self.ec not in EC_MODES:
            raise ConfigError(f"--ec must be one of {EC_MODES}, got {self.ec!r}")
        if self.ec != "none" and not version.extended_comfort:
            raise ConfigError(f"--ec {self.ec}: {version.label} has no extended comfort (use --metric epdms)")
        if not self.human_filter and not version.human_filter:
            raise ConfigError(f"--human-filter: {version.label} has no human penalty filter (use --metric epdms)")
        if self.rule not in RULES:
            raise ConfigError(f"--rule must be one of {RULES}, got {self.rule!r}")
        if self.rule == "ztrs" and (version.name != "epdms" or self.ec != "none"):
            raise ConfigError("--rule ztrs is ZTRS's EPDMS generator, whose pdm_score has no EC: use --metric epdms --ec none")
        if self.rule == "wote" and (version.name != "pdms" or self.progress_mode != "pool"):
            raise ConfigError("--rule wote is WoTE's NAVSIM v1.0 scorer over the K entries: use --metric pdms "
                              "--progress-mode pool")

    @property
    def version(self) -> MetricVersion:
        return metric_version(self.metric)

    @property
    def filter_on(self) -> bool:
        """The filter can run: switched on and the version has one."""
        return self.human_filter and self.version.human_filter

    def name(self, vocabulary_size: int) -> str:
        """The ``setting`` partition value, e.g. ``epdms-gen_gt-hf_on-ec_none-k8192`` (rule navsim) or
        ``epdms-gen_gt-hf_on-ec_none-ztrs-k8192``."""
        rule = "" if self.rule == "navsim" else f"-{self.rule}"
        return (f"{self.metric}-{self.progress_mode}-hf_{'on' if self.filter_on else 'off'}-ec_{self.ec}{rule}"
                f"-k{vocabulary_size}")

    def describe(self) -> dict:
        return {"metric": self.metric, "progress_mode": self.progress_mode, "human_filter": self.filter_on, "ec": self.ec,
                "rule": self.rule}
