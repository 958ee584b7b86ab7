"""The learner: sampling, losses, the Pareto step and the training loop."""
