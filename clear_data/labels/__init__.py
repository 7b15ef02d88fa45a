"""Vocabulary labels for the field's scorer-training planners (GTRS, ZTRS, Hydra-MDP, WoTE, GoalFlow).

They train a scorer on PDM sub-scores of a fixed trajectory vocabulary for every training
scene and make those labels by looping the official scorer. Here every scene × every entry is
scored in batches (``score``), with the field's EP normalisations (``progress``) and EC options
(``settings``), stored one row per scene (``table``, job shard ``shard``), and written back in the
files their training code loads (``exports``, ``pickles``, ``sources``).
"""
