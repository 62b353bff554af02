# Recipes for people who have `just`; nothing requires it (see README.md for the plain commands).

# The main job on the built-in defaults.
default: main

main:
    cargo run -- sim --laps 3 --out reports/run.mcap

# The test suite (what CI runs, after fmt and clippy).
test:
    cargo test

# Everything CI checks.
ci:
    bash .ci/run

fmt:
    cargo fmt

bench:
    cargo bench
