"""NAVSIM leaderboard submission pickles, written and read without importing navsim.

What NAVSIM writes (v1.1 ``navsim/planning/script/run_create_submission_pickle.py``; the 2024
leaderboard, navtest / private_test_e2e) is one ``pickle.dump`` of::

    {"team_name": …, "authors": …, "email": …, "institution": …, "country / region": …,
     "predictions": [{token: navsim.common.dataclasses.Trajectory, …}]}

a list of one dict (``run_pdm_score_from_submission.py`` asserts one entry: no multi-seed), where
each ``Trajectory`` holds ``poses`` (8, 3) [x, y, heading] in the ego rear-axle frame and
``trajectory_sampling`` = nuPlan's ``TrajectorySampling(num_poses=8, time_horizon=4.0,
interval_length=0.5)``. The scorer reads ``trajectory.poses`` and
``trajectory.trajectory_sampling.{time_horizon, interval_length}`` as attributes.

:func:`navsim_submission_bytes` writes the same dict in one of two forms:

* ``navsim`` (default): every value is pickled *as* a ``navsim.common.dataclasses.Trajectory``
  instance with a ``nuplan…TrajectorySampling`` in it — the opcodes ``pickle.dump`` emits for
  those dataclasses (class by reference, ``NEWOBJ``, state dict, ``BUILD``). Where navsim and
  nuplan-devkit are installed (the leaderboard's evaluator), ``pickle.load`` gives real
  ``Trajectory`` objects; elsewhere it raises ``ModuleNotFoundError`` (use
  :func:`read_navsim_pickle`, which maps the two classes to stand-ins).
* ``plain``: every value is a dict ``{"poses": array, "trajectory_sampling": {"num_poses": 8,
  "time_horizon": 4.0, "interval_length": 0.5}}`` — loads with pickle and NumPy alone, but
  NAVSIM's scorer, which uses attribute access, does not accept it as it is.

Identical to NAVSIM's file once loaded (``navsim`` form): the keys and their order, the one-entry
``predictions`` list, the token → Trajectory mapping, the pose values and the sampling fields.
Not identical: the bytes — protocol 3 with NumPy 1.x global names (``numpy.core.multiarray``) so
that NAVSIM's NumPy 1.23 loads it, where ``pickle.dump`` on Python ≥ 3.8 writes protocol 4 with
frames and a memo; every Trajectory gets its own TrajectorySampling (NAVSIM's default instance
is shared, so its pickle references one object); poses are float64 (NAVSIM annotates float32 but
casts to float64 before scoring, so float64 keeps the scores of the poses we scored); tokens are
in sorted order (NAVSIM's follow its scene loader; it is a dict either way).

``layout="navsim-v2"`` writes NAVSIM v2's two-stage dict instead (v2.x
``run_create_submission_pickle.py``; navhard, the 2025 leaderboard): the same team fields, then
``"first_stage_predictions": [{token: Trajectory}]`` and ``"second_stage_predictions": [{…}]``,
which ``run_pdm_score_from_submission.py`` reads as ``submission_data[...][0]``. Stage two holds
the trajectories of the pseudo-simulation's synthetic scenes (``reactive_tokens_stage_two``); a
submission of this dataset's scenes holds none of those, so its second stage is ``[{}]``. Both
layouts read back here (stage one only).
"""

from __future__ import annotations

import copyreg
import math
import pickle
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from clear_data.errors import SubmissionError
from clear_data.evaluation.submission import HORIZON_S, INTERVAL_S, NUM_POSES, Submission, checked_submission
from clear_data.labels.pickles import PROTO3, STOP, encode
from clear_data.tables.files import atomic_write_bytes

FORMS = ("navsim", "plain")
LAYOUTS = ("navsim-v1", "navsim-v2")  # v1.1 "predictions"; v2 "first_stage_predictions" / "second_stage_predictions"
TRAJECTORY = ("navsim.common.dataclasses", "Trajectory")
SAMPLING = ("nuplan.planning.simulation.trajectory.trajectory_sampling", "TrajectorySampling")
SAMPLING_FIELDS = {"num_poses": NUM_POSES, "time_horizon": HORIZON_S, "interval_length": INTERVAL_S}


@dataclass(frozen=True)
class SubmissionMeta:
    """The leaderboard's team fields (``default_run_create_submission_pickle.yaml``: all required there)."""

    team_name: str = ""
    authors: str = ""
    email: str = ""
    institution: str = ""
    country: str = ""  # stored under "country / region", as NAVSIM does

    def fields(self) -> dict[str, str]:
        return {"team_name": self.team_name, "authors": self.authors, "email": self.email,
                "institution": self.institution, "country / region": self.country}

    @property
    def missing(self) -> list[str]:
        return [k for k, v in self.fields().items() if not v]


# -- writing -------------------------------------------------------------------------------------
def _instance(cls: tuple[str, str], state: list[tuple[str, bytes]]) -> bytes:
    """What ``pickle.dump`` emits for a dataclass instance: GLOBAL cls, (), NEWOBJ, {state}, BUILD."""
    out = [b"c" + cls[0].encode() + b"\n" + cls[1].encode() + b"\n", b")", b"\x81", b"}"]
    for key, value in state:
        out += [encode(key), value, b"s"]
    out.append(b"b")
    return b"".join(out)


def _trajectory(poses: np.ndarray, form: str) -> bytes:
    poses = np.ascontiguousarray(poses, dtype=np.float64)  # (8, 3)
    if form == "plain":
        return encode({"poses": poses, "trajectory_sampling": dict(SAMPLING_FIELDS)})
    sampling = _instance(SAMPLING, [(k, encode(v)) for k, v in SAMPLING_FIELDS.items()])
    return _instance(TRAJECTORY, [("poses", encode(poses)), ("trajectory_sampling", sampling)])


def navsim_submission_bytes(submission: Submission, meta: SubmissionMeta, form: str = "navsim",
                            layout: str = "navsim-v1") -> bytes:
    """The leaderboard pickle of ``submission`` (tokens in sorted order) in ``layout``."""
    if form not in FORMS:
        raise ValueError(f"form must be one of {FORMS}, got {form!r}")
    if layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {LAYOUTS}, got {layout!r}")
    out = [PROTO3, b"}"]
    for key, value in meta.fields().items():
        out += [encode(key), encode(value), b"s"]
    out += [encode("predictions" if layout == "navsim-v1" else "first_stage_predictions"), b"]", b"}"]
    for i in np.argsort(submission.scene_token.astype(str), kind="stable"):
        out += [encode(str(submission.scene_token[i])), _trajectory(submission.poses[i], form), b"s"]
    out += [b"a", b"s"]  # the dict into the list, the list under its key
    if layout == "navsim-v2":
        out += [encode("second_stage_predictions"), b"]", b"}", b"a", b"s"]  # [{}]: no synthetic scenes
    out.append(STOP)
    return b"".join(out)


def write_navsim_submission(path: Path, submission: Submission, meta: SubmissionMeta, form: str = "navsim",
                            layout: str = "navsim-v1") -> None:
    atomic_write_bytes(Path(path), navsim_submission_bytes(submission, meta, form, layout))


# -- reading -------------------------------------------------------------------------------------
class _Trajectory:
    """Stand-in for navsim's Trajectory: NEWOBJ + BUILD fill its ``__dict__``."""


class _Sampling:
    """Stand-in for nuPlan's TrajectorySampling."""


_ALLOWED = {
    TRAJECTORY: _Trajectory,
    SAMPLING: _Sampling,
    ("numpy", "ndarray"): np.ndarray,
    ("numpy", "dtype"): np.dtype,
    ("copyreg", "_reconstructor"): copyreg._reconstructor,  # protocol 0/1 objects
    ("builtins", "object"): object,
}
for _module in ("numpy.core", "numpy._core"):  # NumPy 1.x and 2.x spell the same functions differently
    _ALLOWED[(f"{_module}.multiarray", "_reconstruct")] = np.zeros(1).__reduce__()[0]
    _ALLOWED[(f"{_module}.multiarray", "scalar")] = np.float64(0).__reduce__()[0]
    _ALLOWED[(f"{_module}.numeric", "_frombuffer")] = np.zeros(1).__reduce_ex__(5)[0]  # protocol 5 (Python ≥ 3.14 default)


class _Unpickler(pickle.Unpickler):
    """Loads only what a submission holds: dicts, lists, strings, numbers, arrays and the two dataclasses."""

    def find_class(self, module: str, name: str):
        if (module, name) in _ALLOWED:
            return _ALLOWED[(module, name)]
        raise pickle.UnpicklingError(f"global {module}.{name} has no place in a NAVSIM submission")


def _predictions(path: Path, top) -> dict:
    if not isinstance(top, dict):
        raise SubmissionError(path, f"holds a {type(top).__name__}, NAVSIM's submission is a dict")
    if "predictions" in top:
        key, entries = "predictions", top["predictions"]
    elif "first_stage_predictions" in top:
        key, entries = "first_stage_predictions", top["first_stage_predictions"]
        second = top.get("second_stage_predictions") or [{}]
        if any(len(d) for d in second if isinstance(d, dict)):
            raise SubmissionError(path, "two-stage submission: stage-two tokens are synthetic scenes, evaluated here only "
                                        "in one stage (drop second_stage_predictions)", field="second_stage_predictions")
    else:
        raise SubmissionError(path, f"no 'predictions' key (have {sorted(map(str, top))})", field="predictions")
    if not isinstance(entries, list) or len(entries) != 1 or not isinstance(entries[0], dict):
        what = f"a list of {len(entries)}" if isinstance(entries, list) else f"a {type(entries).__name__}"
        raise SubmissionError(path, f"must be a list of one token → trajectory dict (one seed, as NAVSIM's "
                                    f"run_pdm_score_from_submission asserts), got {what}", field=key)
    return entries[0]


def _unpack(value) -> tuple[object, object]:
    """(poses, trajectory_sampling or None) of a Trajectory, a plain dict or a bare array."""
    if isinstance(value, _Trajectory):
        value = value.__dict__
    if isinstance(value, dict):
        return value.get("poses"), value.get("trajectory_sampling")
    return value, None


def _sampling_problem(sampling) -> str | None:
    if sampling is None:
        return None
    fields = sampling.__dict__ if isinstance(sampling, _Sampling) else sampling
    if not isinstance(fields, dict):
        return f"is a {type(sampling).__name__}"
    try:
        ok = (fields.get("num_poses") == NUM_POSES and math.isclose(fields.get("time_horizon"), HORIZON_S)
              and math.isclose(fields.get("interval_length"), INTERVAL_S))
    except TypeError:
        ok = False
    if ok:
        return None
    got = {k: fields.get(k) for k in SAMPLING_FIELDS}
    return f"is {got}; evaluation needs {SAMPLING_FIELDS} (8 poses, 0.5 s apart)"


def read_navsim_pickle(path: Path) -> tuple[Submission, SubmissionMeta]:
    """A NAVSIM submission pickle (either form, or NAVSIM's own file): its trajectories and team fields."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            top = _Unpickler(f).load()
    except OSError as exc:
        raise SubmissionError(path, f"cannot open ({exc.strerror})") from None
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError, IndexError, KeyError) as exc:
        raise SubmissionError(path, f"not a readable NAVSIM submission pickle ({type(exc).__name__}: {exc})") from None
    predictions = _predictions(path, top)
    tokens, poses, problems = [], [], []
    for token, value in predictions.items():
        if not isinstance(token, str):
            problems.append((str(token), "scene_token", f"token is a {type(token).__name__}, NAVSIM tokens are strings"))
            continue
        raw, sampling = _unpack(value)
        if (problem := _sampling_problem(sampling)) is not None:
            problems.append((token, "trajectory_sampling", problem))
            continue
        try:
            array = np.asarray(raw, dtype=np.float64)
        except (TypeError, ValueError):
            array = None
        if array is None or array.shape != (NUM_POSES, 3):
            got = "no poses" if raw is None else f"shape {getattr(array, 'shape', None) or type(raw).__name__}"
            problems.append((token, "poses", f"poses must be ({NUM_POSES}, 3) [x, y, heading], got {got}"))
            continue
        tokens.append(token)
        poses.append(array)
    if problems:
        token, field, message = problems[0]
        raise SubmissionError(path, message, token, field, len(problems) - 1)
    submission = checked_submission(path, tokens, np.stack(poses) if poses else np.zeros((0, NUM_POSES, 3)))
    meta = SubmissionMeta(*(str(top.get(k, "")) for k in ("team_name", "authors", "email", "institution", "country / region")))
    return submission, meta


def read_navsim_submission(path: Path) -> Submission:
    return read_navsim_pickle(path)[0]
