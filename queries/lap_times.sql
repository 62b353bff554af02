-- Complete laps, fastest first, with the gap to the fastest (pitwall query queries/lap_times.sql --table summary=laps.laps.parquet).
SELECT
    source_file,
    lap,
    lap_time_s,
    lap_time_s - MIN(lap_time_s) OVER () AS gap_s,
    distance_m,
    max_speed_m_s,
    max_abs_ay_m_s2
FROM summary
WHERE lap_complete
ORDER BY lap_time_s
