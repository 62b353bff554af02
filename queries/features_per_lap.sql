-- Per-lap Pearson correlation of one residual with one candidate feature, over the residual
-- table (`pitwall features`): shows whether a dependence holds lap after lap.
-- `{target}` and `{feature}` are replaced by column names; the table is `residuals`.
SELECT
    lap,
    COUNT(*) AS n,
    CORR({target}, {feature}) AS pearson
FROM residuals
GROUP BY lap
ORDER BY lap
