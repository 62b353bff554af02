-- Per-lap summary of one residual column of the residual table (`pitwall residuals`).
-- `{col}` is replaced by a residual column name (plan_dvx, ..., mpc_ds) before the query runs
-- through polars SQL; the table is registered as `residuals`.
-- p95_abs: 95th percentile of the absolute residual (linear interpolation between ranks).
SELECT
    lap,
    COUNT({col}) AS n,
    AVG({col}) AS mean,
    SQRT(AVG({col} * {col})) AS rms,
    QUANTILE_CONT(ABS({col}), 0.95) AS p95_abs
FROM residuals
GROUP BY lap
ORDER BY lap
