//! Gaussian-process regression: exact ARD-RBF GPs, hyperparameters, scalable solves.
