//! End-to-end tests of the experiment on a short configuration.
