"""Grounded driving QA per scene, ReCogDrive QA import, and the scene prompt the LLM reads.

Flow of one log: :func:`log_observations` (tables → arrays) → :func:`scene_facts` (the grounded
values) → :func:`scene_prompt` (what the ego perceives, no answer) and :func:`scene_qa` (one
seeded phrasing per question type) → :func:`qa_table`. :func:`parse_answer` reads any answer text
back to its value, which is what exact-match metrics compare; :func:`view_prompt` shortens a stored
prompt for a model that is slow per token (:class:`PromptView`).
"""

from clear_data.qa.config import QaConfig
from clear_data.qa.context import (
                                   QaMap,
                                   QaMaps,
                                   SceneObservation,
                                   build_qa_map,
                                   camera_index,
                                   log_observations,
                                   scene_history,
                                   scene_index,
)
from clear_data.qa.facts import INFLUENTIAL, ROAD_TYPES, SIGNALS, SceneFacts, scene_facts
from clear_data.qa.generate import QaPair, qa_pair, scene_qa, waypoints_text
from clear_data.qa.prompt import PROMPT_VERSION, PromptView, scene_prompt, view_prompt
from clear_data.qa.recogdrive import (
                                   ImportedRecord,
                                   MalformedRecord,
                                   QaImportError,
                                   UnmatchedRecord,
                                   match_record,
                                   read_recogdrive,
)
from clear_data.qa.table import IMPORT_STAGE, STAGE, TABLE, QaRow, generated_rows, imported_rows, qa_table, scene_prompts
from clear_data.qa.templates import CASES, QA_TYPES, ParsedAnswer, Templates, load_templates, parse_answer

__all__ = [
    "CASES", "IMPORT_STAGE", "INFLUENTIAL", "ImportedRecord", "MalformedRecord", "PROMPT_VERSION", "ParsedAnswer",
    "PromptView", "QA_TYPES", "QaConfig", "QaImportError", "QaMap", "QaMaps", "QaPair", "QaRow", "ROAD_TYPES", "SIGNALS", "STAGE",
    "SceneFacts", "SceneObservation", "TABLE", "Templates", "UnmatchedRecord", "build_qa_map", "camera_index",
    "generated_rows", "imported_rows", "load_templates", "log_observations", "match_record", "parse_answer", "qa_pair",
    "qa_table", "read_recogdrive", "scene_facts", "scene_history", "scene_index", "scene_prompt", "scene_prompts", "scene_qa", "view_prompt", "waypoints_text",
]
