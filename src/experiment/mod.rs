//! The paper's iterative experiment: Non-GPR, GPR-Plan, GPR-MPC and Double-GPR.
