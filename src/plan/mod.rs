//! Offline trajectory planning: curvature-optimal and time-optimal.
