"""The networks ``clear-data train`` knows: model name → (job module, function).

Kept apart from ``pipelines.train`` so the CLI can list them without importing torch.
"""

MODELS = {
    "vae": ("pipelines.train_vae", "train_vae"),
    "decoder": ("pipelines.train_decoder", "train_decoder"),
    "scheduler": ("pipelines.train_scheduler", "train_scheduler"),
    "scorer": ("pipelines.train_scorer", "train_scorer"),
    "llm": ("pipelines.train_llm", "train_llm"),
}
