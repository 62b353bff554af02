//! The high-fidelity plant (two-track vehicle), baseline driver and recording.
