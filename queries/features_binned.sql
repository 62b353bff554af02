-- Binned profile of one residual against one candidate feature (`pitwall features`): the
-- conditional mean and spread of the residual in equal-width bins of the feature.
-- `{target}`, `{feature}` are column names; `{lo}` and `{width}` the lower edge and width of
-- the bins (the caller clamps the top edge into the last bin with `{bins}`).
SELECT
    bin,
    COUNT(*) AS n,
    AVG(x) AS feature_mean,
    AVG(y) AS residual_mean,
    STDDEV(y) AS residual_std
FROM (
    SELECT
        {feature} AS x,
        {target} AS y,
        LEAST(FLOOR(({feature} - ({lo})) / ({width})), {bins} - 1) AS bin
    FROM residuals
) AS binned
GROUP BY bin
ORDER BY bin
