"""Cross-Attention Scorer: the candidates' F_traj reading H_LLM (or the visual features) → a pdms estimate each."""
