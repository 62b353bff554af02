//! Track geometry: centre-line spline, curvature, widths, Frenet projection.
