"""Multi-run tools: hyperparameter sweeps, the evaluation of multi-seed runs,
the ablation study and the result figures."""
