//! Model-predictive tracking control with GP compensation.
