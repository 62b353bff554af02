-- Summary of one residual column over all rows of the residual table (`pitwall residuals`).
-- `{col}` is replaced by a residual column name; the table is registered as `residuals`.
SELECT
    COUNT({col}) AS n,
    AVG({col}) AS mean,
    SQRT(AVG({col} * {col})) AS rms,
    QUANTILE_CONT(ABS({col}), 0.95) AS p95_abs
FROM residuals
