"""The cognition LLM: Qwen 3.5 text model, its tokenizer, QA sequences and hidden-state extraction.

Importing this package sets ``HF_HUB_OFFLINE`` / ``TRANSFORMERS_OFFLINE`` (unless already set):
models and tokenizers load from local directories only, nothing is ever downloaded.

* :mod:`.tokenizer` — a small byte-level BPE trained on the QA corpus (tests, demo), save/load,
  the ChatML formatting every sequence uses;
* :mod:`.model` — tiny Qwen 3.5 presets built from a config in code; a real checkpoint
  (``--base DIR``, the vision-language one's text tower included) loaded from a directory;
* :mod:`.sequences` — QA pairs → token ids with answer-only labels, padded batches, and batches
  whose pairs share one encoding of their scene prompt;
* :mod:`.hidden` — hidden states of chosen layers for the last K prompt tokens (or all), float16;
* :mod:`.config`, :mod:`.corpus`, :mod:`.task`, :mod:`.evaluate`, :mod:`.report` — full fine-tuning on
  the ``qa`` table with the shared loop (``clear-data train llm``): held-out split, answer-only loss,
  length-bucketed batches, exact match per question type against the majority answer, perplexity;
* :mod:`.features` — the ``llm_features`` table (``clear-data llm-features``): what is fed per scene
  and what is kept.
"""

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
