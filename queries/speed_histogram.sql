-- Speed histogram per lap, 5 m/s bins (pitwall query queries/speed_histogram.sql --table laps=laps.parquet).
-- speed_bin_m_s is the lower edge of the bin; time_s = samples / rate.
SELECT
    source_file,
    lap,
    FLOOR(SQRT(vx * vx + vy * vy) / 5.0) * 5.0 AS speed_bin_m_s,
    COUNT(*) AS samples,
    SUM(0.05) AS time_s_at_20_hz
FROM laps
GROUP BY source_file, lap, speed_bin_m_s
ORDER BY source_file, lap, speed_bin_m_s
