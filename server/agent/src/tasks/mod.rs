//! The paper's experiments (section 5), each a seeded, reproducible run with its metric.

pub mod free_space;
