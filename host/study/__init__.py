"""Study: the paper's experiments and what they show. Experiments, figures, the seeds' paired
comparisons, the Monte-Carlo sweep and the fault matrix. Above run."""
