//! Nominal parameter identification.
