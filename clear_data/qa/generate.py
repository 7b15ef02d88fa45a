"""Grounded QA pairs of one scene: a phrasing drawn per question type, filled from the scene's facts.

The draw is seeded by ``(seed, scene token, question type)`` alone, so a scene's pairs do not
depend on which other scenes are generated with it, nor on their order. Every pair records its
question type, the grounded ``answer_value`` (a string: the case, a label value, or the rounded
waypoints) and ``answer_numbers`` (the rounded numbers its text shows, in :data:`CASES` order).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

from clear_data.errors import SceneError
from clear_data.qa.facts import SceneFacts
from clear_data.qa.templates import ANY, CASES, LABELS, QA_TYPES, Templates, answer_value, fmt_field
from clear_data.qa.text import fmt
from clear_data.trajectory.maneuvers import MANEUVER_NAMES


@dataclass(frozen=True)
class QaPair:
    scene_token: str
    qa_type: str
    question: str
    answer: str
    answer_value: str
    answer_numbers: tuple[float, ...]
    question_template: int  # index into the type's questions
    answer_template: int  # index into the case's answers


def qa_rng(seed: int, token: str, qa_type: str) -> np.random.Generator:
    """The generator of one (scene, type) draw: independent of every other scene and type."""
    digest = hashlib.sha256(f"{token}|{qa_type}".encode()).digest()
    return np.random.default_rng([int(seed), int.from_bytes(digest[:8], "little")])


def waypoints_text(plan: np.ndarray) -> str:
    """``(x, y, heading), …`` at 0.1 m and 0.01 rad, ReCogDrive's order."""
    return ", ".join(f"({fmt(p[0], 1)}, {fmt(p[1], 1)}, {fmt(p[2], 2)})" for p in np.asarray(plan).reshape(-1, 3))


def case_and_fields(facts: SceneFacts, qa_type: str) -> tuple[str, dict]:
    """The answer case of a type and the values of its placeholders (label values or raw numbers)."""
    j = facts.junction
    if qa_type == "scene":
        fields = {"signal": facts.signal}
        if facts.road_type == "approaching_junction":
            fields["distance"] = j.distance_m
        return facts.road_type, fields
    if qa_type == "signal":
        return facts.signal, ({"distance": j.distance_m} if facts.signal != "none" else {})
    if qa_type == "lead_vehicle":
        lead = facts.lead
        return ("yes", {"gap": lead.gap_m, "speed": lead.speed_mps}) if lead else ("no", {})
    if qa_type == "vru":
        v = facts.vrus
        return ("yes", {"count": v.count, "category": v.categories[0], "distance": v.distances_m[0]}) if v.count else ("no", {})
    if qa_type == "influential":
        d = facts.influential_distance_m
        return facts.influential, ({"distance": d} if d is not None else {})
    if qa_type == "maneuver":
        if facts.maneuver not in MANEUVER_NAMES:
            raise SceneError(facts.token, f"scenes.maneuver {facts.maneuver!r} is not one of {MANEUVER_NAMES}")
        return ANY, {"maneuver": facts.maneuver}
    if qa_type == "stop_go":
        return facts.stop_go, {}
    if qa_type == "plan":
        return ANY, {"waypoints": waypoints_text(facts.plan)}
    raise ValueError(f"unknown question type {qa_type!r}")


def qa_pair(facts: SceneFacts, qa_type: str, templates: Templates, seed: int) -> QaPair:
    rng = qa_rng(seed, facts.token, qa_type)
    case, values = case_and_fields(facts, qa_type)
    q = int(rng.integers(len(templates.questions[qa_type])))
    a = int(rng.integers(len(templates.answers[qa_type][case])))
    labels = {n: values[n] for n in CASES[qa_type][case] if n in LABELS}
    text_fields = {n: fmt_field(n, values[n]) for n in CASES[qa_type][case] if n not in LABELS}
    for name, value in labels.items():
        phrases = templates.labels[name][value]
        text_fields[name] = phrases[int(rng.integers(len(phrases)))]
    answer = templates.answers[qa_type][case][a].format(**text_fields)
    _, value, numbers = answer_value(qa_type, case, labels, text_fields)
    return QaPair(facts.token, qa_type, templates.questions[qa_type][q], answer, value, numbers, q, a)


def scene_qa(facts: SceneFacts, templates: Templates, seed: int, types: tuple[str, ...] = QA_TYPES) -> list[QaPair]:
    """One pair per question type, in ``types`` order."""
    return [qa_pair(facts, t, templates, seed) for t in types]
