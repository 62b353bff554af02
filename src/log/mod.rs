//! Recorded logs: readers (MCAP JSON, ROS 2, CSV, Parquet), ingest processing, lap tables.
