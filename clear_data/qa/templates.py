"""QA phrasings as data, checked so every answer can be read back to its grounded value.

The job loads ``pipelines/configs/qa.toml`` and hands the parsed dict to :func:`load_templates`;
this library never reads a pipelines file. A template file has, per question type, a list of
``questions`` and per *case* a list of ``answers`` (e.g. ``lead_vehicle.answers.yes``), plus
``labels``: phrases for the values a placeholder stands for (``{signal}``, ``{category}``,
``{maneuver}``). Which placeholders a case's answers hold is fixed here (:data:`CASES`), each
exactly once; numbers are written by the library (:data:`NUMERIC` decimals).

Every answer template compiles to a regular expression, so :func:`parse_answer` turns any text
one of them produced — a stored answer or a model's generation — back into ``(case, value,
numbers)``. Loading renders every template with every label phrase and refuses (``ConfigError``,
naming type, case and template) any that does not parse back to what it was rendered from, so an
ambiguous phrasing never reaches a table. Exact-match metrics compare parsed values.
"""

from __future__ import annotations

import itertools
import re
import string
from dataclasses import dataclass

from clear_data.errors import ConfigError
from clear_data.qa.facts import INFLUENTIAL, ROAD_TYPES, SIGNALS
from clear_data.qa.objects import VRU_CATEGORIES
from clear_data.qa.text import NUMBER, fmt, numbers_in
from clear_data.tables import digest_json
from clear_data.trajectory.maneuvers import MANEUVER_NAMES

TEMPLATES_VERSION = 1
ANY = "any"  # the one case of types whose value comes from a label
CASES: dict[str, dict[str, tuple[str, ...]]] = {  # type → case → placeholders (numeric ones in answer_numbers order)
    "scene": {"junction": ("signal",), "approaching_junction": ("distance", "signal"), "road": ("signal",),
              "car_park": ("signal",)},
    "signal": {"red": ("distance",), "green": ("distance",), "none": ()},
    "lead_vehicle": {"yes": ("gap", "speed"), "no": ()},
    "vru": {"yes": ("count", "category", "distance"), "no": ()},
    "influential": {k: (("distance",) if k != "none" else ()) for k in INFLUENTIAL},
    "maneuver": {ANY: ("maneuver",)},
    "stop_go": {"stop": (), "go": ()},
    "plan": {ANY: ("waypoints",)},
}
QA_TYPES: tuple[str, ...] = tuple(CASES)
LABELS: dict[str, tuple[str, ...]] = {"signal": SIGNALS, "category": VRU_CATEGORIES, "maneuver": MANEUVER_NAMES}
NUMERIC: dict[str, int] = {"distance": 1, "gap": 1, "speed": 1, "count": 0}  # placeholder → decimals
WAYPOINTS = rf"\((?:{NUMBER}, ){{2}}{NUMBER}\)(?:, \((?:{NUMBER}, ){{2}}{NUMBER}\))*"
assert set(CASES["scene"]) == set(ROAD_TYPES)


@dataclass(frozen=True, eq=False)
class Templates:
    version: int
    questions: dict[str, tuple[str, ...]]  # type → phrasings
    answers: dict[str, dict[str, tuple[str, ...]]]  # type → case → phrasings
    labels: dict[str, dict[str, tuple[str, ...]]]  # label set → value → phrases
    digest: str  # of the content: goes into the markers
    patterns: dict[str, dict[str, tuple[re.Pattern, ...]]]  # type → case → compiled answers (parse_answer)


@dataclass(frozen=True)
class ParsedAnswer:
    case: str
    value: str  # the grounded value answer_value stores
    numbers: tuple[float, ...]  # answer_numbers


def _fields(template: str, where: str) -> list[str]:
    try:
        parsed = list(string.Formatter().parse(template))
    except ValueError as exc:
        raise ConfigError(f"{where}: {exc} in {template!r}") from None
    names = [name for _, name, spec, conv in parsed if name is not None]
    if any(spec or conv for _, name, spec, conv in parsed if name is not None):
        raise ConfigError(f"{where}: placeholders take no format spec or conversion: {template!r}")
    return names


def _compile(template: str, labels: dict[str, dict[str, tuple[str, ...]]]) -> re.Pattern:
    parts = []
    for literal, name, _, _ in string.Formatter().parse(template):
        parts.append(re.escape(literal))
        if name is None:
            continue
        if name in LABELS:
            phrases = sorted((p for ps in labels[name].values() for p in ps), key=lambda p: (-len(p), p))
            parts.append(f"(?P<{name}>" + "|".join(re.escape(p) for p in phrases) + ")")
        elif name == "waypoints":
            parts.append(f"(?P<waypoints>{WAYPOINTS})")
        else:
            parts.append(f"(?P<{name}>{NUMBER})")
    return re.compile("".join(parts))


def _phrases(raw, where: str) -> tuple[str, ...]:
    if not isinstance(raw, list) or not raw or not all(isinstance(p, str) and p.strip() for p in raw):
        raise ConfigError(f"{where}: expected a non-empty list of non-empty strings")
    if len(set(raw)) != len(raw):
        raise ConfigError(f"{where}: a phrasing is listed twice")
    return tuple(raw)


def _labels(raw) -> dict[str, dict[str, tuple[str, ...]]]:
    if not isinstance(raw, dict) or set(raw) != set(LABELS):
        raise ConfigError(f"qa templates: [labels] must define exactly {sorted(LABELS)}, got {sorted(raw or {})}")
    out = {}
    for name, values in LABELS.items():
        table = raw[name]
        if not isinstance(table, dict) or set(table) != set(values):
            raise ConfigError(f"qa templates: labels.{name} must define exactly {sorted(values)}, got {sorted(table or {})}")
        out[name] = {v: _phrases(table[v], f"qa templates: labels.{name}.{v}") for v in values}
        seen = [p for v in values for p in out[name][v]]
        if len(set(seen)) != len(seen):
            raise ConfigError(f"qa templates: labels.{name}: a phrase stands for two values")
    return out


def load_templates(data: dict) -> Templates:
    """Templates from a parsed TOML dict, each answer checked to parse back (see the module docstring)."""
    if not isinstance(data, dict):
        raise ConfigError("qa templates: expected a table")
    version = data.get("version")
    if version != TEMPLATES_VERSION:
        raise ConfigError(f"qa templates: version must be {TEMPLATES_VERSION}, got {version!r}")
    unknown = set(data) - set(QA_TYPES) - {"version", "labels"}
    if unknown:
        raise ConfigError(f"qa templates: unknown sections {sorted(unknown)} (question types: {', '.join(QA_TYPES)})")
    labels = _labels(data.get("labels"))
    questions, answers = {}, {}
    for qa_type, cases in CASES.items():
        section = data.get(qa_type)
        if not isinstance(section, dict) or set(section) != {"questions", "answers"}:
            raise ConfigError(f"qa templates: [{qa_type}] must hold exactly `questions` and `answers`")
        questions[qa_type] = _phrases(section["questions"], f"qa templates: {qa_type}.questions")
        for q in questions[qa_type]:
            if _fields(q, f"qa templates: {qa_type}.questions"):
                raise ConfigError(f"qa templates: {qa_type}.questions take no placeholders: {q!r}")
        raw = section["answers"]
        if not isinstance(raw, dict) or set(raw) != set(cases):
            raise ConfigError(f"qa templates: {qa_type}.answers must define exactly {sorted(cases)}, got {sorted(raw or {})}")
        answers[qa_type] = {}
        for case, needed in cases.items():
            where = f"qa templates: {qa_type}.answers.{case}"
            answers[qa_type][case] = _phrases(raw[case], where)
            for template in answers[qa_type][case]:
                names = _fields(template, where)
                if sorted(names) != sorted(needed):
                    raise ConfigError(f"{where}: {template!r} must hold each of {list(needed) or 'no placeholder'} "
                                      f"exactly once, holds {names}")
    content = {"version": version, "labels": labels, "questions": questions, "answers": answers}
    patterns = {t: {c: tuple(_compile(a, labels) for a in phr) for c, phr in cases.items()} for t, cases in answers.items()}
    templates = Templates(version, questions, answers, labels, digest_json(content), patterns)
    _check_round_trip(templates)
    return templates


_SAMPLE = {"distance": 12.3, "gap": 4.5, "speed": 6.7, "count": 2, "waypoints": "(1.0, 0.0, 0.00), (2.5, -0.1, 0.01)"}


def _check_round_trip(templates: Templates) -> None:
    """Render every answer with every label phrase; each must parse back to its own case and values."""
    for qa_type, cases in CASES.items():
        for case, needed in cases.items():
            label_names = [n for n in needed if n in LABELS]
            for index, template in enumerate(templates.answers[qa_type][case]):
                options = [[(v, p) for v, ps in templates.labels[n].items() for p in ps] for n in label_names]
                for combo in itertools.product(*options):
                    fields = {n: fmt_field(n, _SAMPLE[n]) for n in needed if n not in LABELS}
                    fields.update({n: p for n, (_, p) in zip(label_names, combo)})
                    text = template.format(**fields)
                    expected = answer_value(qa_type, case, {n: v for n, (v, _) in zip(label_names, combo)},
                                            {n: fields[n] for n in fields})
                    got = parse_answer(templates, qa_type, text)
                    if got is None or (got.case, got.value, got.numbers) != expected:
                        raise ConfigError(f"qa templates: {qa_type}.answers.{case}[{index}] {template!r} is ambiguous: "
                                          f"{text!r} reads back as {got}")


def fmt_field(name: str, value) -> str:
    """A placeholder's text: numbers with their fixed decimals, waypoints as given."""
    return str(value) if name == "waypoints" else fmt(value, NUMERIC[name])


def answer_value(qa_type: str, case: str, labels: dict[str, str], fields: dict[str, str]) -> tuple[str, str, tuple[float, ...]]:
    """(case, answer_value, answer_numbers) of an answer given its case, label values and formatted fields."""
    numbers = tuple(float(fields[n]) + 0.0 for n in CASES[qa_type][case] if n in NUMERIC)
    if qa_type == "scene":
        return case, f"{case}|{labels['signal']}", numbers
    if qa_type == "maneuver":
        return case, labels["maneuver"], numbers
    if qa_type == "plan":
        return case, fields["waypoints"], tuple(numbers_in(fields["waypoints"]))
    return case, case, numbers


def parse_answer(templates: Templates, qa_type: str, text: str) -> ParsedAnswer | None:
    """The case, value and numbers of an answer text, or None when no template of the type matches it."""
    if qa_type not in templates.answers:
        return None
    text = text.strip()
    for case, patterns in templates.patterns[qa_type].items():
        for pattern in patterns:
            match = pattern.fullmatch(text)
            if match is None:
                continue
            groups = match.groupdict()
            labels = {n: next(v for v, ps in templates.labels[n].items() if groups[n] in ps) for n in groups if n in LABELS}
            fields = {n: g for n, g in groups.items() if n not in LABELS}
            return ParsedAnswer(*answer_value(qa_type, case, labels, fields))
    return None
