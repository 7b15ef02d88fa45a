"""The cognition LLM: Qwen 3.5 text model, its tokenizer, QA sequences and hidden-state extraction.

Importing this package sets ``HF_HUB_OFFLINE`` / ``TRANSFORMERS_OFFLINE`` (unless already set):
models and tokenizers load from local directories only, nothing is ever downloaded.

* :mod:`.tokenizer` — a small byte-level BPE trained on the QA corpus (tests, demo), save/load,
  the ChatML formatting every sequence uses;
* :mod:`.model` — tiny Qwen 3.5 presets built from a config in code; a real checkpoint
  (``--base DIR``, the vision-language one's text tower included) loaded from a directory;
* :mod:`.sequences` — QA pairs → token ids with answer-only labels, padded batches;
* :mod:`.hidden` — hidden states of chosen layers for the last K prompt tokens (or all), float16.
"""

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
