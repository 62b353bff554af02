-- Per-lap summary from the lap table (pitwall query queries/lap_summary.sql --table laps=laps.parquet).
-- lap_time_s is the last sample's time into the lap (the interpolated lap time is in the
-- summary table <out>.laps.parquet; see lap_times.sql).
SELECT
    source_file,
    lap,
    lap_complete,
    MIN(t) AS t_start_s,
    MAX(lap_time_s) AS lap_time_s,
    COUNT(*) AS samples,
    AVG(SQRT(vx * vx + vy * vy)) AS mean_speed_m_s,
    MAX(SQRT(vx * vx + vy * vy)) AS max_speed_m_s,
    MAX(ABS(vy_dot + vx * yaw_rate)) AS max_abs_ay_m_s2,
    MAX(ABS(e_y)) AS max_abs_e_y_m,
    MAX(ABS(steer)) AS max_abs_steer_rad
FROM laps
GROUP BY source_file, lap, lap_complete
ORDER BY source_file, lap
