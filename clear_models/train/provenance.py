"""What a run was trained on, and the checks that refuse to combine runs that do not belong together.

Every run directory's ``run.json`` records, beside its settings,

* ``data``: the fingerprint of the ``splits`` table it was trained under, its role, the sorted logs
  it trained on and the validation logs it was measured on (``clear_data.splits.Splits.data``);
* ``upstream``: for every model it consumed, the sha256 of that model's weight files
  (:func:`~clear_models.train.checkpoint.weights_sha256`): decoder → vae; scorer and scheduler →
  decoder (whose pools and F_traj they learn from) and llm (whose H_LLM they read).

``plan``, ``report`` and the ``clear-decoder`` pool generator call :func:`check_split` and
:func:`check_upstream` before they combine runs, so a retrained decoder or a new split is a
one-line error instead of a scorer silently reading features of another embedding.
"""

from __future__ import annotations

import json
from pathlib import Path

from clear_data.errors import ConfigError, NoDataError
from clear_models.train.checkpoint import weights_sha256

RUN_FILE = "run.json"


def read_run(run_dir: Path) -> dict:
    """A run's ``run.json``; a named error when the run (or its provenance) is missing."""
    path = Path(run_dir) / RUN_FILE
    if not path.is_file():
        raise NoDataError(f"{run_dir}: no {RUN_FILE}; not a `clear-data train` run directory")
    record = json.loads(path.read_text())
    if "data" not in record:
        raise ConfigError(f"{run_dir}: trained before runs recorded their data (no splits fingerprint in {RUN_FILE}); "
                          "retrain it after `clear-data split`")
    return record


def check_split(run_dir: Path, splits) -> dict:
    """The run's ``data`` entry, refused when it was trained under another ``splits`` table than ``splits``."""
    data = read_run(run_dir)["data"]
    if data["splits"] != splits.fingerprint:
        raise ConfigError(f"{run_dir}: trained under splits {data['splits'][:12]}…, the dataset's splits table is now "
                          f"{splits.fingerprint[:12]}…; retrain it (`clear-data train … --restart`)")
    return data


def check_upstream(run_dir: Path, model: str, producer_dir: Path, actual: str | None = None) -> None:
    """Refuse ``run_dir`` unless its ``upstream[model]`` is the sha256 of the weights in ``producer_dir`` (``actual``,
    when the caller has hashed them already)."""
    recorded = read_run(run_dir).get("upstream", {}).get(model)
    actual = actual or weights_sha256(producer_dir)
    if recorded != actual:
        was = f"{recorded[:12]}…" if recorded else "no " + model
        raise ConfigError(f"{run_dir}: trained with {model} {was}, but {producer_dir} holds {actual[:12]}…; retrain it "
                          f"on that {model} or pass the {model} run it was trained with")
