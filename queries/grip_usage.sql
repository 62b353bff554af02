-- Combined acceleration per lap: how much of a friction circle the laps use
-- (pitwall query queries/grip_usage.sql --table laps=laps.parquet). a_x = vx_dot - vy yaw_rate,
-- a_y = vy_dot + vx yaw_rate (body frame, kinematic).
SELECT
    source_file,
    lap,
    MAX(SQRT(POWER(vx_dot - vy * yaw_rate, 2) + POWER(vy_dot + vx * yaw_rate, 2))) AS max_abs_a_m_s2,
    AVG(SQRT(POWER(vx_dot - vy * yaw_rate, 2) + POWER(vy_dot + vx * yaw_rate, 2))) AS mean_abs_a_m_s2,
    MIN(vx_dot - vy * yaw_rate) AS max_braking_m_s2,
    MAX(vx_dot - vy * yaw_rate) AS max_traction_m_s2
FROM laps
GROUP BY source_file, lap
ORDER BY source_file, lap
