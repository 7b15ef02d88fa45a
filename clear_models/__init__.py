"""clear_models: CLEAR's networks and their training, over the tables clear_data writes.

One folder per network of the paper (vae/, decoder/, scheduler/, scorer/, llm/), with its config
presets, model and loss; nn/ the shared blocks (adaLN Mixer block, patch embedding, the frozen PCA
head); data/ the streaming loader and typed batch records; train/ the one training loop,
checkpoints and the training log; features/ the frozen visual backbone; planner.py the three
networks assembled (scheduler → decoder → scorer). torch lives here only.
"""
