# Recipes for people who have `just`; nothing requires it (see README.md for the plain commands).

# The main job on the built-in defaults.
default: main

main:
    cargo run -- experiment --preset quick --out reports/quick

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
