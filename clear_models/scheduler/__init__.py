"""Adaptive Scheduler: learned queries over H_LLM → one logit per scheme (α_k, N_k) (the paper's section 3.3)."""
