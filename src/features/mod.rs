//! Feature-correlation selection for the GP inputs.
