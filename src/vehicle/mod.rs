//! The paper's nominal single-track model, its parameters and linearisation.
