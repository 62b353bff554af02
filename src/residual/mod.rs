//! Residual targets for planning and MPC.
