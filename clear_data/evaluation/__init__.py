"""Evaluate a planner's submission: read it (table or NAVSIM pickle), report NAVSIM's per-token scores, export it.

``submission`` reads and checks one trajectory per scene token (``Submission``,
``read_submission``, ``write_submission``); ``results`` turns the scores table of ``clear-data
score``'s machinery into NAVSIM's CSV columns and averages (``token_scores``); ``navsim_pickle``
writes and reads the leaderboard's submission pickle without importing navsim.
"""
